# Coin-gatherer with the full ASA stack, as the paper ran it: the original experiment's crude
# region walkers (the suite's default skill set; 40 decisions at least for all 6 coins), TRPO
# high level 300 x 5,000 high-level steps, horizon 50, gamma 0.99, GAE lambda 1.0 (the
# original learner, garage's TRPO, uses none), MLP 32x32; new skill TRPO 300 x 20,000
# low-level steps, horizon 800, MLP 64x64; skill cap 150.
# For a quick look (ASA forced to add a skill at iteration 3, about a minute):
#   asa run examples/coin_gatherer.yaml --out runs/quick_look --set iterations=8 \
#     decision_rule.kind=manual decision_rule.iterations=[3] skill_training.iterations=5
name: coin_gatherer_asa
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/CoinGatherer-v0
  skill_cap: 150              # low-level steps per skill execution at most
adapter:
  kind: options               # state-terminated options agent, SB3 high level
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 100               # env copies sampled together (5000 steps = 50 per copy)
  horizon: 50                 # high-level steps per episode
  gamma: 0.99
  gae_lambda: 1.0             # the original learner's (with 0.95 the base delivered no coin)
budget:
  iterations: 300             # high-level training iterations
  steps_per_iteration: 5000   # high-level steps per iteration
# ---- the ASA method: this block is the same in examples/maze_bot.yaml (tests check it) ----
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20               # 0.4% of a 5000-step batch: rarer sequences give noisy f-scores
  min_f_score: 2.0
  max_duration: t_max         # only sequences the new skill can finish within its step limit
decision_rule:
  kind: f_score_jump
  factor: 1.5                 # the paper's rule: add when the top f-score jumps 1.5x ...
  max_skills: 1
  deadline: 0.25              # ... or, if it never jumps, at a quarter of the run (extension)
  max_policy_entropy: 0.5     # but not while the high level is undecided: its policy_entropy is
                              # above half the uniform policy's (extension)
reward:
  kind: hypercube
  eps: 0.1
skill_goal:
  dims: changed              # drop state dims the sequence never changed (e.g. coin flags) from the goal
stop_function:
  kind: end_region
  eps: 0.1
  t_max: skill_cap            # the hierarchy's cap of one skill execution (env.skill_cap)
integrator:
  kind: start_obs_avg
skill_training:
  kind: sb3
  algorithm: trpo
  net_arch: [64, 64]
  early_stop_plateau: 20      # stop once the success rate has not risen for 20 iterations
  warm_start: replay          # fit the policy to the candidate's own skills replayed from its starts
  time_feature: true          # the policy also sees steps / horizon (LIDAR alone cannot time a motion)
  keep_best: true             # RL may drift a warm-started policy: end with its best iteration
  # ---- budget of the new skill: per environment, the paper's ----
  iterations: 300
  steps_per_iteration: 20000
  horizon: 800
  num_envs: 64
