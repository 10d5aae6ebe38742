# expect: :2 budget: missing required field
name: bad
env: {kind: asa/CoinGatherer-v0}
