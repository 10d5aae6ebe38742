# expect: :6 detector.kind: unknown detector kind 'tri'; did you mean 'trie'
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
detector: {kind: tri}
