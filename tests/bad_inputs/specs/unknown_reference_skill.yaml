# expect: :8 reference_skill.name: .*no reference skill 'ideel'; did you mean 'ideal'
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2, steps_per_iteration: 40}
decision_rule: {kind: never}
reference_skill:
  name: ideel
  at_iteration: 1
