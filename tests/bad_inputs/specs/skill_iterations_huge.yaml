# expect: :6 skill_training: iterations = 100000000000 is implausibly large
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
skill_training: {kind: sb3, iterations: 100000000000}
