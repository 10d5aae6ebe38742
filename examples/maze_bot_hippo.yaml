# Maze-bot with the HiPPO-like baseline: latent skills and manager learned from scratch,
# no ASA (decision rule `never`). The paper's HiPPO comparison, at the original experiment's
# Maze-bot settings: latent dimension 3, period uniform in 3..5.
# For a quick look: asa run examples/maze_bot_hippo.yaml --budget iterations=20
name: maze_bot_hippo
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MazeBot-v0
  skill_cap: 20               # only used by skills ASA would add
  penalty_per: decision       # -0.05 per high-level step (see MazeBotSuite; agent_step: per agent step)
adapter:
  kind: hippo
  latent_dim: 3               # the original experiment's latent dimension
  period_min: 3               # the original experiment's time commitment: p ~ U{3..5}
  period_max: 5               #   low-level steps per decision (mean 4)
  horizon: 100                # manager decisions per episode (high-level steps)
  num_envs: 16
  gamma: 0.9                  # per manager decision, as maze_bot.yaml
  # low_level_steps_per_iteration left unset: 5000 high-level steps x mean period 4 = 20000
  clip_range: 0.1
  epochs: 10
  minibatches: 4
  learning_rate: 0.0003
budget:
  iterations: 80
  steps_per_iteration: 5000   # high-level steps per iteration (-> low-level via mean period)
detector:
  kind: trie
decision_rule:
  kind: never
reward:
  kind: hypercube
  eps: 0.1
skill_training:
  kind: sb3
stop_function:
  kind: end_region
  eps: 0.1
  t_max: 20
integrator:
  kind: start_obs_avg
