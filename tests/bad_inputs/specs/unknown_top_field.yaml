# expect: :6 budgett: unknown field 'budgett'; did you mean 'budget'
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
budgett: {iterations: 2}
