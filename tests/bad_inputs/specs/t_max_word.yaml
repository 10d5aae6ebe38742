# expect: :6 stop_function.t_max: Input should be a valid integer or 'skill_cap' \(got 'cap'\)
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
stop_function: {kind: end_region, t_max: cap}
