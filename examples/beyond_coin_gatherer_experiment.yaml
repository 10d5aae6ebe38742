# Issue 32, item 4, pre-registered (results/beyond/PREREGISTRATION.md states the hypotheses,
# conditions, seeds, metric and test; this file is that grid, committed with it before any of
# its runs). Every condition on one commit, from a snapshot checkout of it:
#   bash examples/run_at_commit.sh COMMIT examples/beyond_coin_gatherer_experiment.yaml results/beyond/coin_gatherer
#
#   asa               the shared ASA block of examples/coin_gatherer.yaml, unchanged;
#   pseudo_rehearsal  the same with integrator {kind: pseudo_rehearsal} (its defaults) in place
#                     of start_obs_avg;
#   max_skills_3      the same with decision_rule.max_skills 3 (acquisition goes on after the
#                     first skill; the deadline adds only the first);
#   base              no ASA (context: the shared block's gain on seeds never run before).
name: beyond_coin_gatherer
seeds: [200, 201, 202, 203, 204, 205, 206, 207]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return, added_skill_share]
final_window: 10
band: [25, 75]
conditions:
  - name: asa
    spec: coin_gatherer.yaml
  - name: pseudo_rehearsal
    spec: coin_gatherer.yaml
    overrides: {integrator: {kind: pseudo_rehearsal}}
  - name: max_skills_3
    spec: coin_gatherer.yaml
    overrides: {decision_rule: {max_skills: 3}}
  - name: base
    spec: coin_gatherer_base.yaml
hypotheses:
  - {name: P1, condition: pseudo_rehearsal, over: asa}
  - {name: P2, condition: max_skills_3, over: asa}
gains:
  - {condition: pseudo_rehearsal, over: asa}
  - {condition: max_skills_3, over: asa}
  - {condition: asa, over: base}
  - {condition: pseudo_rehearsal, over: base}
  - {condition: max_skills_3, over: base}
figures:
  - {name: beyond, conditions: [base, asa, pseudo_rehearsal, max_skills_3]}
