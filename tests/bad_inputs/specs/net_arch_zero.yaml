# expect: :4 adapter.net_arch.0: Input should be greater than or equal to 1
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, net_arch: [0]}
budget: {iterations: 2}
