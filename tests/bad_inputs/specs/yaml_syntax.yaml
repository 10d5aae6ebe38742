# expect: :4 \(column [0-9]+\): YAML syntax error
name: bad
env: {kind: asa/CoinGatherer-v0
budget: {iterations: 2}
