# Coin-gatherer base run: the same agent and budget without ASA (decision rule `never`).
# Variant with a 25-step high-level horizon: with 50 steps the base run delivers all 6 coins.
# Budgets are the paper's; for a quick look: asa run examples/coin_gatherer_base.yaml --budget iterations=20
name: coin_gatherer_h25_base
seed: 0
output_dir: runs/{name}/seed{seed}
env:
  kind: asa/CoinGatherer-v0
  skills: shortest_path       # the shortest-path region walkers this variant was run with
  skill_cap: 150              # low-level steps per skill execution at most
adapter:
  kind: options               # state-terminated options agent, SB3 high level
  algorithm: trpo
  net_arch: [32, 32]
  num_envs: 100               # env copies sampled in lockstep (5000 steps = 50 per copy)
  horizon: 25                 # high-level steps per episode: too few to deliver all 6 coins
                              # with the 5-skill workaround (pick, region, S, S, S)
  gamma: 0.99
budget:
  iterations: 300             # high-level training iterations
  steps_per_iteration: 5000   # high-level steps per iteration
detector:
  kind: trie
  min_length: 2
  max_length: 5
  min_count: 20              # 0.4% of a 5000-step batch: rarer sequences give noisy f-scores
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
  iterations: 100             # the paper trains 300; success plateaus well before 100 here
  steps_per_iteration: 20000
  horizon: 800
  num_envs: 64
stop_function:
  kind: end_region
  eps: 0.1
  t_max: 150
integrator:
  kind: start_obs_avg
