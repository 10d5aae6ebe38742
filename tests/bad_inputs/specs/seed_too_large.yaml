# expect: :3 seed: Input should be less than or equal to 4294967295
name: bad
seed: 18446744073709551616
env: {kind: asa/CoinGatherer-v0}
budget: {iterations: 2}
