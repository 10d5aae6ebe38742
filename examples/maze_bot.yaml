# Maze-bot with the full ASA stack on the state-terminated options agent (TRPO high level),
# the paper's set-up. The skill set has forward / backward / turn-left but no turn-right.
# ASA settings (detector, reward eps, decision rule, integrator) are the Coin-gatherer example's,
# plus three Maze-bot findings (results/maze_bot/README.md): discrete wheel commands, a
# detector limit on sequence duration (max_duration = t_max) and a replay warm start with a
# time feature for the new skill.
# For a quick look: asa run examples/maze_bot.yaml --budget iterations=10
name: maze_bot_asa
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MazeBot-v0
  skill_cap: 20               # low-level steps per skill execution at most (the paper's cap)
  penalty_per: decision       # -0.05 per high-level step (see MazeBotSuite; agent_step: per agent step)
  discrete_actions: true      # wheel commands in {-1, 0, 1} as in the original; skills are unchanged
adapter:
  kind: options
  algorithm: trpo
  net_arch: [32, 32]
  horizon: 100                # high-level steps per episode
  gamma: 0.9
budget:
  iterations: 80              # high-level training iterations
  steps_per_iteration: 5000   # high-level steps per iteration
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20
  min_f_score: 2.0
  max_duration: 20            # = stop_function.t_max: only sequences a new skill can finish in time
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
  iterations: 500
  steps_per_iteration: 2500
  horizon: 50
  num_envs: 16
  early_stop_success_rate: 0.95
  time_feature: true          # the policy also sees steps / horizon (LIDAR alone cannot time a motion)
  warm_start: replay          # fit the policy to the candidate's own skills replayed from its starts
  keep_best: true             # RL may drift a warm-started policy: end with its best iteration
stop_function:
  kind: end_region
  eps: 0.1
  t_max: 20
integrator:
  kind: start_obs_avg
