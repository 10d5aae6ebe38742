# Coin-gatherer with the HiPPO-like baseline: latent skills and manager learned from scratch,
# no ASA (decision rule `never`). The paper's HiPPO comparison, at the original experiment's
# Coin-gatherer settings: latent dimension 18, period uniform in 2..23, horizon 50 decisions,
# 300 iterations of 5,000 high-level steps, gamma 0.99.
# The whole run took 7.6 min on 2 shared CPU cores (load 1.3-2.7; benchmarks/bench_hippo.txt);
# for a quick look: asa run examples/coin_gatherer_hippo.yaml --budget iterations=20
name: coin_gatherer_hippo
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/CoinGatherer-v0
  skill_cap: 150              # only used by skills ASA would add
adapter:
  kind: hippo
  latent_dim: 18              # the original experiment's latent dimension (= 17 skills + 1)
  period_min: 2               # the original experiment's time commitment: p ~ U{2..23}
  period_max: 23              #   low-level steps per decision (mean 12.5)
  horizon: 50                 # the original's 50 manager decisions per episode
  num_envs: 50
  gamma: 0.99                 # the original's discount per manager decision
  # low_level_steps_per_iteration left unset: 5000 high-level steps x mean period 12.5 = 62500
  clip_range: 0.1
  epochs: 10
  minibatches: 4
  learning_rate: 0.0003
  latent_dependent_baseline: false
budget:
  iterations: 300             # the original's 300 training iterations
  steps_per_iteration: 5000   # of 5,000 high-level steps (-> low-level via the mean period)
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
  t_max: 150
integrator:
  kind: start_obs_avg
