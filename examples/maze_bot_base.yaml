# Maze-bot base run: the options agent of maze_bot.yaml without ASA (decision rule `never`).
# The skill set has forward / backward / turn-left but no turn-right.
# ASA settings (detector, reward eps, decision rule, integrator) are the Coin-gatherer example's.
# For a quick look: asa run examples/maze_bot_base.yaml --budget iterations=10
name: maze_bot_base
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
decision_rule:
  kind: never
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
stop_function:
  kind: end_region
  eps: 0.1
  t_max: 20
integrator:
  kind: start_obs_avg
