# ASA plugged onto the HiPPO-like baseline on Maze-bot: HiPPO learns its latent skills from
# scratch, ASA watches the manager's latent choices, and a detected missing skill becomes a
# new latent (executed by the trained skill with its end-region stop function). HiPPO at the
# original experiment's Maze-bot settings (latent dimension 3, period uniform in 3..5).
# For a quick look: asa run examples/maze_bot_hippo_asa.yaml --budget iterations=20
name: maze_bot_hippo_asa
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/MazeBot-v0
  skill_cap: 20               # low-level steps per execution of the added skill at most
  penalty_per: decision       # -0.05 per high-level step (see MazeBotSuite; agent_step: per agent step)
adapter:
  kind: hippo
  latent_dim: 3               # the original experiment's latent dimension; ASA adds one
  period_min: 3               # the original experiment's time commitment: p ~ U{3..5}
  period_max: 5               #   low-level steps per decision (mean 4)
  horizon: 100                # manager decisions per episode (high-level steps)
  num_envs: 16
  gamma: 0.9                  # as maze_bot.yaml
  clip_range: 0.1
  epochs: 10
  minibatches: 4
  learning_rate: 0.0003
budget:
  iterations: 80
  steps_per_iteration: 5000   # high-level steps per iteration (-> low-level via mean period)
# ---- the ASA method of maze_bot.yaml, but for the warm start: HiPPO's latents are no skill
# ---- objects a candidate could be replayed with, so the new skill is learned by RL alone ----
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
  warm_start: none            # (maze_bot.yaml: replay; HiPPO exposes no replayable skills)
  time_feature: true          # the policy also sees steps / horizon (LIDAR alone cannot time a motion)
  keep_best: true             # RL may drift a warm-started policy: end with its best iteration
  # ---- budget of the new skill: per environment, the paper's ----
  iterations: 500
  steps_per_iteration: 2500
  horizon: 50
  num_envs: 16
