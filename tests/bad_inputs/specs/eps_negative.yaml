# expect: :6 reward.eps: Input should be greater than 0
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
reward: {kind: hypercube, eps: -0.1}
