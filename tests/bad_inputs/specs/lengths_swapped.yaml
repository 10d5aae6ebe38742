# expect: :6 detector: max_length=2 is smaller than min_length=5
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2, steps_per_iteration: 40}
detector: {kind: trie, min_length: 5, max_length: 2}
