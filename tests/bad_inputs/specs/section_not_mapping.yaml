# expect: :4 adapter: must be a mapping
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: options
budget: {iterations: 2}
