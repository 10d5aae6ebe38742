# expect: :6 decision_rule.deadline: Input should be greater than 0
name: bad
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: options, num_envs: 4, horizon: 5}
budget: {iterations: 2}
decision_rule: {kind: f_score_jump, deadline: 0}
