# expect: :5 budget.iterations: Input should be a valid integer
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: true}
