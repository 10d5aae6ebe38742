# Maze-bot with the fixed-duration option-critic high level and the full ASA stack, on the
# well-posed variant (penalty per decision) of maze_bot.yaml: options are the original two
# skills (forward, turn left; no right turn); ASA adds its new skill as an option that ends in
# the sequence's end region. Env, budget and the ASA method block are maze_bot.yaml's.
# For a quick look: asa run examples/maze_bot_option_critic.yaml --out runs/quick_oc --set iterations=6
name: maze_bot_option_critic
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MazeBot-v0
  skill_cap: 20               # low-level steps per skill execution at most (the paper's cap)
  skills: [forward, turn_left]  # the original hierarchy (backward: a named option)
  penalty_per: decision       # -0.05 per high-level step; low_level_step: per agent step
  discrete_actions: true      # wheel commands in {-1, 0, 1} as in the original
adapter:
  kind: option_critic         # Q(s, w) critic + softmax policy over options, A2C over SMDP steps
  num_envs: 50
  horizon: 100                # high-level steps per episode (as maze_bot.yaml)
  gamma: 0.9                  # discount per high-level step (as maze_bot.yaml)
  gae_lambda: 0.95            # A2C's own (its sweep's); the options agent's TRPO uses 1.0
  n_steps: 10                 # high-level steps per env copy between two updates
  net_arch: [32, 32]          # shared torso under the Q and pi heads
  # lr / advantage / entropy_coef: with the adapter's defaults (1e-3, q_minus_v, 0.01) the
  # policy over options stayed near uniform for most of 80 iterations (commit f5dd1da:
  # results/maze_bot_backward/README.md, conditions *_a2c_default); these learned fastest in a 30-iteration sweep on seed 0
  lr: 0.003
  option_policy: softmax      # or epsilon_greedy (over Q) with epsilon / epsilon_final
  temperature: 1.0
  advantage: gae              # A = GAE(lambda) of the sampled returns; or q_minus_v = Q(s, w) - V(s)
  entropy_coef: 0.0
  value_coef: 0.5
  option_durations: null      # keep the suite's fixed durations (forward/backward 5, turn 3)
budget:
  iterations: 80              # high-level training iterations
  steps_per_iteration: 5000   # high-level steps per iteration
# ---- the ASA method: this block is the same in examples/coin_gatherer.yaml (tests check it) ----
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
  iterations: 500
  steps_per_iteration: 2500
  horizon: 50
  num_envs: 16
