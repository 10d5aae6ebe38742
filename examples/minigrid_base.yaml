# MiniGrid's DoorKey-8x8 base run: the agent, env and budget of minigrid.yaml without ASA
# (decision rule `never`; detection still runs and is logged). The options unlock, forward,
# turn_left, turn_right, no option that walks to the goal; 0.05 per decision; TRPO high level
# 60 x 1,024 high-level steps.
#   asa run examples/minigrid_base.yaml
name: minigrid_base
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MiniGridDoorKey-v0
  size: 8                     # MiniGrid-DoorKey-8x8
  skill_cap: 12               # low-level steps per skill execution at most: a sequence with
                              # unlock (about 10 steps) is longer, so the detector leaves it out
  decision_cost: 0.05         # reward -0.05 per decision (as Maze-bot's)
adapter:
  kind: options               # state-terminated options agent, SB3 high level
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 32                # env copies sampled together (1024 steps = 32 per copy)
  horizon: 16                 # high-level steps per episode
  gamma: 0.99
  gae_lambda: 1.0
budget:
  iterations: 60              # high-level training iterations
  steps_per_iteration: 1024   # high-level steps per iteration
# ---- the ASA method of minigrid.yaml (only the decision rule differs) ----
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20
  min_f_score: 2.0
  max_duration: t_max         # only sequences the new skill can finish within its step limit
decision_rule:
  kind: never
reward:
  kind: hypercube
  eps: 0.1
skill_goal:
  dims: changed               # the goal is the position and direction: the flags do not change
stop_function:
  kind: end_region
  eps: 0.1
  t_max: skill_cap
integrator:
  kind: start_obs_avg
skill_training:
  kind: sb3
  algorithm: trpo
  net_arch: [64, 64]
  early_stop_plateau: 20
  warm_start: replay
  time_feature: true
  keep_best: true
  # ---- budget of the new skill, for this env ----
  iterations: 40
  steps_per_iteration: 2048
  horizon: 24
  num_envs: 16
