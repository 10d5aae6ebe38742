# Coin-gatherer with the full ASA stack: ASA decides by itself when to add a skill.
# Variant closer to the paper's text: one-tile step skills and a 100-step high-level horizon.
# Budgets are the paper's; for a quick look: asa run examples/coin_gatherer.yaml --budget iterations=20
name: coin_gatherer_atomic_asa
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/CoinGatherer-v0
  skills: shortest_path       # the shortest-path region walkers this variant was run with
  skill_cap: 150              # low-level steps per skill execution at most
  step_length: 1              # step skills = the atomic actions, as the paper's text says
adapter:
  kind: options               # state-terminated options agent, SB3 high level
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 100               # env copies sampled in lockstep (5000 steps = 50 per copy)
  horizon: 100                # high-level steps per episode (the paper: ~50 episodes per 5000 steps)
  gamma: 0.99
budget:
  iterations: 300             # high-level training iterations
  steps_per_iteration: 5000   # high-level steps per iteration
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20              # 0.4% of a 5000-step batch: rarer sequences give noisy f-scores
  min_f_score: 2.0
decision_rule:
  kind: f_score_jump
  factor: 1.5
  max_skills: 1
reward:
  kind: hypercube
  eps: 0.1
skill_training:
  kind: sb3
  algorithm: trpo
  net_arch: [64, 64]
  iterations: 100             # the paper trains 300; success plateaus well before 100 here
  steps_per_iteration: 20000
  horizon: 800
  num_envs: 64
  early_stop_success_rate: 0.95   # stop once 95% of training episodes succeed for 10 iterations
stop_function:
  kind: end_region
  eps: 0.1
  t_max: 150
integrator:
  kind: start_obs_avg
