# expect: :6 detector.min_cont: unknown field 'min_cont'; did you mean 'min_count'
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
detector: {kind: trie, min_cont: 3}
