# expect: :4 adapter: steps_per_iteration \(40\) must be at least num_envs \(100\)
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 100}
budget: {iterations: 2, steps_per_iteration: 40}
