# expect: :3 output_dir: .*uses \['run'\]; only \{name\} and \{seed\}
name: bad
output_dir: runs/{run}/{seed}
env: {kind: asa/CoinGatherer-v0}
budget: {iterations: 2}
