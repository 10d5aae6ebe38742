# expect: :3 output_dir: .*not a valid template
name: bad
output_dir: runs/{name
env: {kind: asa/CoinGatherer-v0}
budget: {iterations: 2}
