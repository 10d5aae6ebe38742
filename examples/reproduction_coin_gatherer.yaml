# The pre-registered reproduction grid on Coin-gatherer (results/PREREGISTRATION.md states the
# hypotheses, conditions, seeds, metric and test; this file is that grid, committed with it).
# Every condition runs on one commit, from a snapshot checkout of it (results/README.md says how).
#   asa experiment examples/reproduction_coin_gatherer.yaml --out results/reproduction/coin_gatherer
#
# Three ASA methods, each against the same base runs:
#   asa               the shared ASA block of examples/coin_gatherer.yaml, with this project's
#                     extensions (deadline, entropy guard, max_duration, skill_goal changed,
#                     replay warm start, time feature, keep_best, plateau stop);
#   asa_original      the paper's method as the original code ran it online: uniform null
#                     model, counts without each trajectory's last skill, lengths 2-5,
#                     min_count 10, min f-score 2, add when the top f-score exceeds 1.5x the
#                     previous iteration's, the new unit the mean of the sequence's skills'
#                     units (subpath_avg), no extension, the new skill trained for the full 300
#                     iterations;
#   asa_paper_method  asa_original with the paper's formula instead: the empirical null model
#                     and every window counted (the two differ only in the null count).
name: reproduction_coin_gatherer
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
workers: 2
order: seed                   # whole seeds land first
metrics: [avg_discounted_return, avg_return, policy_entropy]
final_window: 10
band: [25, 75]                # the paper's Coin-gatherer plots
conditions:
  - name: asa                 # first: ideal and bad wait for its decision iteration
    spec: coin_gatherer.yaml
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
  - name: base
    spec: coin_gatherer_base.yaml
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
  - name: asa_original
    spec: coin_gatherer.yaml
    overrides: &original
      detector: {min_count: 10, null_model: uniform, drop_last_step: true, max_duration: null}
      decision_rule: {kind: f_score_jump, factor: 1.5, window: 1, max_skills: 1, deadline: null,
                      max_policy_entropy: null}
      skill_goal: {dims: all}
      integrator: {kind: subpath_avg}
      skill_training: {warm_start: none, time_feature: false, keep_best: false,
                       early_stop_plateau: null,
                       # sb3-contrib's update, as at 82d6a22 (PREREGISTRATION.md, addendum)
                       fisher: autograd, fvp_sub_sampling: 1, critic_fit: minibatch}
  - name: asa_paper_method
    spec: coin_gatherer.yaml
    overrides:
      detector: {min_count: 10, null_model: empirical, drop_last_step: false, max_duration: null}
      decision_rule: {kind: f_score_jump, factor: 1.5, window: 1, max_skills: 1, deadline: null,
                      max_policy_entropy: null}
      skill_goal: {dims: all}
      integrator: {kind: subpath_avg}
      skill_training: {warm_start: none, time_feature: false, keep_best: false,
                       early_stop_plateau: null,
                       # sb3-contrib's update, as at 82d6a22 (PREREGISTRATION.md, addendum)
                       fisher: autograd, fvp_sub_sampling: 1, critic_fit: minibatch}
  - name: ideal               # the suite's ideal skill (crude walker to the drop-off area)
    spec: coin_gatherer_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad                 # random moves
    spec: coin_gatherer_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  - name: ideal_original      # the same, at asa_original's iteration, integrated as it integrates
    spec: coin_gatherer_base.yaml
    overrides: &original_reference
      detector: {min_count: 10, null_model: uniform, drop_last_step: true, max_duration: null}
      integrator: {kind: subpath_avg}
    reference_skill: {name: ideal, at_iteration: asa_original}
  - name: bad_original
    spec: coin_gatherer_base.yaml
    overrides: *original_reference
    reference_skill: {name: bad, at_iteration: asa_original}
  # Fig. 2b: asa_original's skill added by hand at the paper's iterations
  - name: original_at_19
    spec: coin_gatherer.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [19]}}
  - name: original_at_49
    spec: coin_gatherer.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [49]}}
  - name: original_at_79
    spec: coin_gatherer.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [79]}}
  - name: original_at_109
    spec: coin_gatherer.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [109]}}
  - name: original_at_139
    spec: coin_gatherer.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [139]}}
  - name: hippo
    spec: coin_gatherer_hippo.yaml
    seeds: [0, 1, 2, 3]
hypotheses:                   # results/PREREGISTRATION.md; answered in summary.md
  - {name: H1, condition: asa, over: base, seeds: [8, 9, 10, 11, 12, 13, 14, 15]}
  - {name: H3-coin, condition: asa_original, over: base, seeds: [0, 1, 2, 3, 4, 5, 6, 7]}
quality:
  - {asa: asa, ideal: ideal, bad: bad}
  - {asa: asa_original, ideal: ideal_original, bad: bad_original}
gains:
  - {condition: asa, over: base}               # H1 (seeds 8-15), and on all 16 seeds
  - {condition: asa_original, over: base}      # H3
  - {condition: asa_paper_method, over: base}
  - {condition: asa_original, over: asa_paper_method}
  - {condition: asa, over: asa_original}
  - {condition: ideal, over: base}
  - {condition: original_at_19, over: base}
  - {condition: original_at_49, over: base}
  - {condition: original_at_79, over: base}
  - {condition: original_at_109, over: base}
  - {condition: original_at_139, over: base}
  - {condition: asa_original, over: original_at_79}
figures:
  - {name: fig2a, conditions: [base, asa_original, asa, hippo]}
  - {name: fig2b, conditions: [base, original_at_19, original_at_49, original_at_79,
                               original_at_109, original_at_139, asa_original]}
  - {name: fig4, conditions: [ideal, asa, bad], common_seeds: true}
  - {name: fig4_original, conditions: [ideal_original, asa_original, bad_original],
     common_seeds: true}
