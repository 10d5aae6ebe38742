# expect: :3 seed: Input should be greater than or equal to 0
name: bad
seed: -1
env: {kind: asa/CoinGatherer-v0}
budget: {iterations: 2}
