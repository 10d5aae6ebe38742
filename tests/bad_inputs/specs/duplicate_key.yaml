# expect: :5 budget: duplicate key \(first at line 4\)
name: bad
env: {kind: asa/CoinGatherer-v0}
budget: {iterations: 2}
budget: {iterations: 3}
