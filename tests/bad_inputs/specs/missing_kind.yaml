# expect: :6 detector: missing 'kind'
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
detector: {min_count: 3}
