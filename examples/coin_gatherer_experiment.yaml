# The paper's Coin-gatherer experiments: base run vs ASA, and the skill-quality comparison
# (ASA's skill vs an ideal and a bad skill added at the iteration ASA chose, same seed).
# HiPPO is compared in the 25-step variant (coin_gatherer_h25_experiment.yaml), where the base
# run does not already deliver all 6 coins.
#   asa experiment examples/coin_gatherer_experiment.yaml
name: coin_gatherer
output_dir: results/coin_gatherer
seeds: [0, 1, 2]
workers: 2
metrics: [avg_return, avg_discounted_return]
final_window: 10
conditions:
  - name: base
    spec: coin_gatherer_base.yaml
  - name: asa
    spec: coin_gatherer.yaml
  - name: ideal
    spec: coin_gatherer_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad
    spec: coin_gatherer_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
quality: {asa: asa, ideal: ideal, bad: bad}
figures:                      # extra plots <name>_<metric>.png next to the all-conditions one
  - {name: skill_quality, conditions: [ideal, asa, bad]}
