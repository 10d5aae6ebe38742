# Maze-bot with the full ASA stack on the state-terminated options agent (TRPO high level), on
# the well-posed variant of the paper's task: the original hierarchy's two skills (forward, 5
# low-level steps; turn left, 3), no right turn, LIDAR only; the -0.05 time penalty charged per
# decision (penalty_per: decision), so that walking to the goal pays. The paper's own unit,
# per low-level step, is `env: {penalty_per: low_level_step}` (maze_bot_experiment.yaml runs
# both). Budgets are the paper's: TRPO high level 80 x 5,000 high-level steps, horizon 100,
# gamma 0.9, MLP 32x32; new skill 500 x 2,500 low-level steps, horizon 50, MLP 64x64.
# For a quick look: asa run examples/maze_bot.yaml --out runs/quick_maze --set iterations=6 \
#   decision_rule.kind=manual decision_rule.iterations=[3] skill_training.iterations=5
name: maze_bot_asa
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MazeBot-v0
  skill_cap: 20               # low-level steps per skill execution at most (the paper's cap)
  skills: [forward, turn_left]  # the original hierarchy (backward: a named option)
  penalty_per: decision       # -0.05 per high-level step; low_level_step: per agent step
  discrete_actions: true      # wheel commands in {-1, 0, 1} as in the original
adapter:
  kind: options
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 50                # env copies sampled together (5000 steps = 100 per copy)
  horizon: 100                # high-level steps per episode
  gamma: 0.9
  gae_lambda: 1.0             # the original learner's (garage's TRPO uses none), as coin_gatherer.yaml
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
