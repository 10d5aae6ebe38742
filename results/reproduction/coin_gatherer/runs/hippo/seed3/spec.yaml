# resolved asa-plugin spec: every default filled in
name: coin_gatherer_hippo
seed: 3
output_dir: runs/{name}/seed{seed}
checkpoint_every: 10
skill_goal: {dims: all, max_change_rate: 0.25}
env: {kind: asa/CoinGatherer-v0, skill_cap: 150, step_length: 7, skills: original}
adapter:
  kind: hippo
  latent_dim: 18
  period_min: 2
  period_max: 23
  num_envs: 50
  horizon: 50
  low_level_steps_per_iteration: null
  gamma: 0.99
  low_level_gamma: null
  gae_lambda: 0.95
  clip_range: 0.1
  epochs: 10
  minibatches: 4
  update_tanh: exact
  value_inputs: all
  learning_rate: 0.0003
  ent_coef_manager: 0.01
  ent_coef_skill: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  normalize_advantage: true
  latent_dependent_baseline: false
  skill_net_arch: [64, 64]
  manager_net_arch: [32, 32]
  value_net_arch: [64, 64]
  init_log_std: 0.0
  torch_threads: 1
  sampler: numpy
  skill_cap: null
budget: {iterations: 300, steps_per_iteration: 5000}
detector: {kind: trie, min_length: 2, max_length: 5, min_count: 10, min_f_score: 2.0, null_model: empirical,
  max_duration: null, drop_last_step: false}
decision_rule: {kind: never}
reward: {kind: hypercube, eps: 0.1}
skill_training:
  kind: sb3
  algorithm: trpo
  net_arch: [64, 64]
  iterations: 300
  steps_per_iteration: 20000
  horizon: 800
  num_envs: 16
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
  early_stop_plateau: null
  early_stop_min_delta: 0.01
  keep_best: false
  time_feature: false
  compiled_run: true
  warm_start: none
  warm_start_epochs: 1000
  warm_start_learning_rate: 0.003
  torch_threads: 1
integrator: {kind: start_obs_avg}
stop_function: {kind: end_region, eps: 0.1, t_max: 150}
retire_unused: null
reference_skill: null
