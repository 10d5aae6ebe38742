# The paper's Maze-bot experiments with the original hierarchy (forward + turn left; the right
# turn is missing) and the ASA method block of coin_gatherer_experiment.yaml:
#   1. as the paper ran it: -0.05 per low-level step (paper_*), 5 seeds: base, ASA, ideal
#      (turn right), bad (random commands), and base + a one-step stall added at ASA's
#      iteration (does a cheap stall alone give the paper's gain?);
#   2. well-posed: -0.05 per decision, so that walking to the goal pays, 8 seeds: base, ASA,
#      ideal, bad; ASA triggered by hand at iterations 10 and 40 on 4 seeds (Fig. 3b);
#   3. the fixed-duration option-critic agent with and without ASA, well-posed, 8 seeds;
#   4. HiPPO at the original's settings (latent dimension 3, period U{3..5}), 4 seeds, alone
#      and with ASA.
#   asa experiment examples/maze_bot_experiment.yaml
name: maze_bot
# results: asa experiment examples/maze_bot_experiment.yaml --out results/maze_bot
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
workers: 2
order: seed                   # every condition of seed 0, then of seed 1, ...: whole seeds land
metrics: [avg_discounted_return, avg_return, avg_episode_length, termination_rate]
final_window: 5
band: [5, 95]                 # the paper's Maze-bot plots
conditions:
  # -- 2. well-posed (penalty per decision)
  - name: asa                 # listed first: ideal and bad wait for its decision iteration
    spec: maze_bot.yaml
  - name: asa_paper_method    # the paper's method alone: the shared block without its extensions
    spec: maze_bot.yaml
    overrides:
      detector: {max_duration: null}
      decision_rule: {deadline: null, max_policy_entropy: null}
      skill_goal: {dims: all}
      skill_training: {warm_start: none, time_feature: false, keep_best: false, early_stop_plateau: null}
    seeds: [0, 1, 2, 3, 4]
  - name: base
    spec: maze_bot_base.yaml
  - name: ideal
    spec: maze_bot_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad
    spec: maze_bot_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  # -- 3. option-critic, well-posed
  - name: oc_asa
    spec: maze_bot_option_critic.yaml
  - name: oc_base
    spec: maze_bot_option_critic.yaml
    overrides: {decision_rule: {kind: never}}
  # -- 2. (cont.) the shared block before the entropy guard (results/maze_bot_block1/, commit f5dd1da)
  - name: asa_without_guard
    spec: maze_bot.yaml
    overrides: {decision_rule: {max_policy_entropy: null}}
  # -- 1. as the paper ran it (penalty per low-level step)
  - name: paper_asa
    spec: maze_bot.yaml
    overrides: {env: {penalty_per: low_level_step}}
    seeds: [0, 1, 2, 3, 4]
  - name: paper_base
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    seeds: [0, 1, 2, 3, 4]
  # the paper-setting base collapses to turning in place and ASA then finds no candidate
  # (f-scores near 1), so the reference skills are added at a fixed iteration: 20, the shared
  # rule's deadline (a quarter of the run)
  - name: paper_ideal
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: ideal, at_iteration: 20}
    seeds: [0, 1, 2, 3, 4]
  - name: paper_bad
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: bad, at_iteration: 20}
    seeds: [0, 1, 2, 3, 4]
  - name: paper_stall
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: stall, at_iteration: 20}
    seeds: [0, 1, 2, 3, 4]
  # -- 2. (cont.) ASA added by hand
  - name: asa_at_10
    spec: maze_bot.yaml
    overrides: {decision_rule: {kind: manual, iterations: [10]}}
    seeds: [0, 1, 2, 3]
  - name: asa_at_40
    spec: maze_bot.yaml
    overrides: {decision_rule: {kind: manual, iterations: [40]}}
    seeds: [0, 1, 2, 3]
  # at iteration 10 no sequence passes the shared detector (f-score >= 2): the same trigger with
  # the detector settings the original used to pick its Maze-bot sequence offline (lengths 3-5,
  # count >= 10, f-score >= 1), under which the trigger at 10 has a sequence to add on every seed
  - name: asa_at_10_offline_detector
    spec: maze_bot.yaml
    overrides:
      decision_rule: {kind: manual, iterations: [10]}
      detector: {min_length: 3, min_count: 10, min_f_score: 1.0}
    seeds: [0, 1, 2, 3]
  # -- 4. HiPPO, well-posed
  - name: hippo
    spec: maze_bot_hippo.yaml
    seeds: [0, 1, 2, 3]
  - name: hippo_asa
    spec: maze_bot_hippo_asa.yaml
    seeds: [0, 1, 2, 3]
  - name: paper_method_goal_deadline   # ablation: the paper's method plus two extensions, skill_goal {dims: changed} and the deadline
    spec: maze_bot.yaml
    overrides:
      detector: {max_duration: null}
      decision_rule: {max_policy_entropy: null}
      skill_training: {warm_start: none, time_feature: false, keep_best: false, early_stop_plateau: null}
    seeds: [0, 1, 2, 3]
quality:
  - {asa: asa, ideal: ideal, bad: bad}
  - {asa: paper_asa, ideal: paper_ideal, bad: paper_bad, also: [paper_stall]}
gains:                        # paired, seed by seed, against the seed spread
  - {condition: asa, over: base}
  - {condition: asa_without_guard, over: base}
  - {condition: asa, over: asa_without_guard}
  - {condition: asa_paper_method, over: base}
  - {condition: paper_method_goal_deadline, over: base}
  - {condition: ideal, over: base}
  - {condition: oc_asa, over: oc_base}
  - {condition: paper_asa, over: paper_base}
  - {condition: paper_ideal, over: paper_base}
  - {condition: paper_stall, over: paper_base}
  - {condition: hippo_asa, over: hippo}
  - {condition: asa_at_10, over: base}
  - {condition: asa_at_10_offline_detector, over: base}
  - {condition: asa_at_40, over: base}
figures:                      # extra plots <name>_<metric>.png next to the all-conditions one
  - {name: fig3a, conditions: [base, asa, hippo]}
  - {name: fig3b, conditions: [base, asa_at_10, asa_at_40, asa], common_seeds: true}   # the hand triggers' seeds 0-3
  - {name: fig3b_offline_detector, conditions: [base, asa_at_10_offline_detector, asa], common_seeds: true}
  - {name: fig4, conditions: [ideal, asa, bad], common_seeds: true}   # seeds where ASA added a skill
  - {name: paper_setting, conditions: [paper_base, paper_asa, paper_ideal, paper_bad, paper_stall]}
  - {name: option_critic, conditions: [oc_base, oc_asa]}
  - {name: hippo, conditions: [hippo, hippo_asa]}
