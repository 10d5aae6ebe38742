# Learning unchanged by the new sampler: the earlier Coin-gatherer base run (shortest-path
# walkers, GAE lambda 0.95; results/coin_gatherer_shortest_path/runs/base, made with the
# lockstep sampler; superseded, kept in commit f5dd1da) rerun with the no-wait sampler and compiled skills on the same 3 seeds.
#   asa experiment benchmarks/sampler_check_experiment.yaml
name: sampler_check
# results: asa experiment benchmarks/sampler_check_experiment.yaml --out results/sampler_check
seeds: [0, 1, 2]
workers: 2
metrics: [avg_discounted_return, avg_return]
final_window: 10
conditions:
  - name: base_shortest_path
    spec: ../examples/coin_gatherer_base.yaml
    overrides:
      env: {skills: shortest_path}
      adapter: {gae_lambda: 0.95}
