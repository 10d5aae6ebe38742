# Follow-up of issue 32's P1, pre-registered (results/beyond/PREREGISTRATION.md, "Follow-up"):
# P1 (pseudo_rehearsal > asa) failed on seeds 200-207 with rows of norm 260-14,000; the
# integrator now bounds the new row's norm (max_row_norm, default 'old'). Fresh seeds, every
# condition on one commit, from a snapshot checkout of it:
#   bash examples/run_at_commit.sh COMMIT examples/beyond_coin_gatherer_bounded_experiment.yaml results/beyond/coin_gatherer_bounded
#
#   asa                          the shared ASA block of examples/coin_gatherer.yaml, unchanged;
#   pseudo_rehearsal             integrator {kind: pseudo_rehearsal} with the bound at its
#                                default, 'old' (the largest norm of the old rows);
#   pseudo_rehearsal_unbounded   the same with max_row_norm null: P1's integrator.
name: beyond_coin_gatherer_bounded
seeds: [300, 301, 302, 303, 304, 305, 306, 307]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return, added_skill_share, policy_entropy]
final_window: 10
band: [25, 75]
conditions:
  - name: asa
    spec: coin_gatherer.yaml
  - name: pseudo_rehearsal
    spec: coin_gatherer.yaml
    overrides: {integrator: {kind: pseudo_rehearsal, max_row_norm: old}}
  - name: pseudo_rehearsal_unbounded
    spec: coin_gatherer.yaml
    overrides: {integrator: {kind: pseudo_rehearsal, max_row_norm: null}}
hypotheses:
  - {name: P1b, condition: pseudo_rehearsal, over: asa}
  - {name: P1c, condition: pseudo_rehearsal, over: pseudo_rehearsal_unbounded}
gains:
  - {condition: pseudo_rehearsal, over: asa}
  - {condition: pseudo_rehearsal, over: pseudo_rehearsal_unbounded}
  - {condition: pseudo_rehearsal_unbounded, over: asa}
figures:
  - {name: bounded, conditions: [asa, pseudo_rehearsal, pseudo_rehearsal_unbounded]}
