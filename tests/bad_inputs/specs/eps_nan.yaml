# expect: :6 stop_function.eps: Input should be a finite number
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
stop_function: {kind: end_region, eps: .nan}
