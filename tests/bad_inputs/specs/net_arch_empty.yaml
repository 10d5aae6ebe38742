# expect: :4 adapter.net_arch: List should have at least 1 item
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, net_arch: []}
budget: {iterations: 2}
