# expect: :5 budget.iterations: Input should be greater than or equal to 1
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 0}
