# MiniGrid's DoorKey-8x8 (the minigrid package: pip install "asa-plugin[minigrid]") with the
# full ASA stack. The options agent has four hand-written options, unlock (fetch the key, open
# the door), forward (walk until blocked), turn_left and turn_right; the option that walks to the
# goal is missing, and the agent reaches the goal through the open door with forward,
# turn_right, forward (envs/minigrid_suite.py says why this task and these options). Every
# decision costs 0.05, on top of MiniGrid's reward 1 - 0.9 * steps / 640 at the goal. TRPO high
# level 60 x 1,024 high-level steps (48 s in a fresh venv at load about 1); the ASA block is
# the one of coin_gatherer.yaml, with the new skill's budget for this env (its skill learns
# within a few iterations from the replayed sequence).
# On seed 0 ASA added asa_1 after iteration 24 for forward, forward, forward, turn_right,
# forward (the agent still pads the walk with blocked forward steps at that point): its end is
# the goal tile, and the skill reached it in 100% of its best training iteration's episodes
# (which keep_best restores; 99.1% in its last one, with the skill factory's fast TRPO update;
# with sb3-contrib's update its best was 99.6% and later iterations drifted to 22%).
#   asa run examples/minigrid.yaml
name: minigrid_asa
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
# ---- the ASA method: the block of coin_gatherer.yaml and maze_bot.yaml ----
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20
  min_f_score: 2.0
  max_duration: t_max         # only sequences the new skill can finish within its step limit
decision_rule:
  kind: f_score_jump
  factor: 1.5
  max_skills: 1
  deadline: 0.25
  max_policy_entropy: 0.5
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
