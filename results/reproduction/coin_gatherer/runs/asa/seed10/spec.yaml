# resolved asa-plugin spec: every default filled in
name: coin_gatherer_asa
seed: 10
output_dir: runs/{name}/seed{seed}
checkpoint_every: 10
skill_goal: {dims: changed, max_change_rate: 0.25}
env: {kind: asa/CoinGatherer-v0, skill_cap: 150, step_length: 7, skills: original}
adapter:
  kind: options
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 100
  horizon: 50
  gamma: 0.99
  gae_lambda: 1.0
  skill_cap: null
  learning_rate: 0.001
  batch_size: null
  n_critic_updates: 10
  target_kl: 0.01
  cg_max_steps: 15
  fisher: analytic
  fvp_sub_sampling: 5
  critic_fit: lbfgs
  critic_steps: 10
  critic_batch_size: null
  n_epochs: 10
  clip_range: 0.2
  record_states: true
  sampler: no_wait
  compiled_skills: true
  numpy_decide: true
  torch_threads: 1
  tensorboard_log: null
budget: {iterations: 300, steps_per_iteration: 5000}
detector: {kind: trie, min_length: 2, max_length: 5, min_count: 20, min_f_score: 2.0, null_model: empirical,
  max_duration: t_max, drop_last_step: false}
decision_rule: {kind: f_score_jump, factor: 1.5, max_skills: 1, min_iteration: 1, window: 1, deadline: 0.25,
  max_policy_entropy: 0.5}
reward: {kind: hypercube, eps: 0.1}
skill_training:
  kind: sb3
  algorithm: trpo
  net_arch: [64, 64]
  iterations: 300
  steps_per_iteration: 20000
  horizon: 800
  num_envs: 64
  gamma: 0.99
  learning_rate: 0.0003
  fisher: analytic
  fvp_sub_sampling: 5
  critic_fit: lbfgs
  critic_steps: 10
  deterministic: true
  n_minibatches: 8
  early_stop_success_rate: null
  early_stop_patience: 10
  early_stop_plateau: 20
  early_stop_min_delta: 0.01
  keep_best: true
  time_feature: true
  compiled_run: true
  warm_start: replay
  warm_start_epochs: 1000
  warm_start_learning_rate: 0.003
  torch_threads: 1
integrator: {kind: start_obs_avg}
stop_function: {kind: end_region, eps: 0.1, t_max: skill_cap}
retire_unused: null
reference_skill: null
