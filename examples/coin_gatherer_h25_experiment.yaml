# The Coin-gatherer experiments with a 25-step high-level horizon (examples/coin_gatherer_h25*.yaml): base run vs ASA, and the skill-quality comparison
# (ASA's skill vs an ideal and a bad skill added at the iteration ASA chose, same seed), and
# HiPPO learning skills and manager from scratch with the same horizon.
#   asa experiment examples/coin_gatherer_h25_experiment.yaml
name: coin_gatherer_h25
# results: asa experiment examples/coin_gatherer_h25_experiment.yaml --out results/coin_gatherer_h25
#   (superseded: its runs are kept in commit f5dd1da, see results/README.md)
seeds: [0, 1, 2]
workers: 2
metrics: [avg_return, avg_discounted_return]
final_window: 10
conditions:
  - name: base
    spec: coin_gatherer_h25_base.yaml
  - name: asa
    spec: coin_gatherer_h25.yaml
  - name: ideal
    spec: coin_gatherer_h25_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad
    spec: coin_gatherer_h25_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  - name: asa_changed         # ASA whose skill goal leaves out the dims its sequence never changed
    spec: coin_gatherer_h25.yaml
    overrides: {skill_goal: {dims: changed}}
  - name: hippo               # HiPPO from scratch (the paper's state-of-the-art comparison),
    spec: coin_gatherer_hippo.yaml  # with the same 25 high-level steps (manager decisions)
    overrides: {adapter: {horizon: 25}}  # gets no reward here (f5dd1da: results/coin_gatherer_h25/hippo_pilots/)
quality: {asa: asa, ideal: ideal, bad: bad, also: [asa_changed]}
figures:                      # extra plots <name>_<metric>.png next to the all-conditions one
  - {name: overall, conditions: [base, asa, asa_changed, hippo]}  # the paper's Fig. 2a set
  - {name: skill_quality, conditions: [ideal, asa_changed, asa, bad]}
