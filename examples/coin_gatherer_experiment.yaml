# The paper's Coin-gatherer experiments, as the paper ran them (original crude region walkers,
# the paper's budgets; the ASA method block is the one of maze_bot_experiment.yaml):
#   Fig. 2a  base vs ASA (ASA decides by itself when to add a skill);
#   Fig. 2b  ASA triggered by hand at iterations 19, 79 and 139;
#   Fig. 4   ASA's skill vs an ideal (crude walker to the drop-off area) and a bad (random
#            moves) skill, each added at the iteration ASA chose on the same seed;
#   HiPPO    from scratch at the original's settings (latent dimension 18, period U{2..23}),
#            4 seeds.
#   asa experiment examples/coin_gatherer_experiment.yaml             (into runs/experiments/)
name: coin_gatherer
# results: asa experiment examples/coin_gatherer_experiment.yaml --out results/coin_gatherer
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
workers: 2
order: seed                   # every condition of seed 0, then of seed 1, ...: whole seeds land
metrics: [avg_discounted_return, avg_return]
final_window: 10
conditions:
  - name: asa                 # first: ideal and bad wait for its decision iteration
    spec: coin_gatherer.yaml
  - name: asa_without_guard   # the shared block before the entropy guard (results/coin_gatherer_block1/, commit f5dd1da)
    spec: coin_gatherer.yaml
    overrides: {decision_rule: {max_policy_entropy: null}}
  - name: asa_paper_method    # the paper's method alone: the shared block without its extensions
    spec: coin_gatherer.yaml
    overrides:
      detector: {max_duration: null}
      decision_rule: {deadline: null, max_policy_entropy: null}
      skill_goal: {dims: all}
      skill_training: {warm_start: none, time_feature: false, keep_best: false, early_stop_plateau: null}
  - name: base
    spec: coin_gatherer_base.yaml
  - name: ideal
    spec: coin_gatherer_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad
    spec: coin_gatherer_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  - name: asa_at_19
    spec: coin_gatherer.yaml
    overrides: {decision_rule: {kind: manual, iterations: [19]}}
  - name: asa_at_79
    spec: coin_gatherer.yaml
    overrides: {decision_rule: {kind: manual, iterations: [79]}}
  - name: asa_at_139
    spec: coin_gatherer.yaml
    overrides: {decision_rule: {kind: manual, iterations: [139]}}
  - name: hippo
    spec: coin_gatherer_hippo.yaml
    seeds: [0, 1, 2, 3]
  - name: paper_method_goal_changed   # ablation: the paper's method plus one extension, skill_goal {dims: changed}
    spec: coin_gatherer.yaml
    overrides:
      detector: {max_duration: null}
      decision_rule: {deadline: null, max_policy_entropy: null}
      skill_training: {warm_start: none, time_feature: false, keep_best: false, early_stop_plateau: null}
    seeds: [0, 1, 2, 3]
quality: {asa: asa, ideal: ideal, bad: bad}
gains:                        # paired, seed by seed, against the seed spread
  - {condition: asa, over: base}
  - {condition: asa_without_guard, over: base}
  - {condition: asa, over: asa_without_guard}
  - {condition: asa_paper_method, over: base}
  - {condition: paper_method_goal_changed, over: base}
  - {condition: paper_method_goal_changed, over: asa_paper_method}
  - {condition: ideal, over: base}
  - {condition: asa_at_19, over: base}     # Fig. 2b, seed by seed
  - {condition: asa_at_79, over: base}
  - {condition: asa_at_139, over: base}
figures:                      # extra plots <name>_<metric>.png next to the all-conditions one
  - {name: fig2a, conditions: [base, asa, hippo]}
  - {name: fig2b, conditions: [base, asa_at_19, asa_at_79, asa_at_139]}
  - {name: fig4, conditions: [ideal, asa, bad], common_seeds: true}   # seeds where ASA added a skill
