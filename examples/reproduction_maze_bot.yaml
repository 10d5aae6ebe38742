# The pre-registered reproduction grid on Maze-bot (results/PREREGISTRATION.md states the
# hypotheses, conditions, seeds, metric and test; this file is that grid, committed with it).
# Every condition runs on one commit, from a snapshot checkout of it (results/README.md says how).
#   asa experiment examples/reproduction_maze_bot.yaml --out results/reproduction/maze_bot
#
# Part 1, well-posed (-0.05 per decision, so that walking to the goal pays), the options agent;
# the three ASA methods as in reproduction_coin_gatherer.yaml (asa: the shared block with its
# extensions; asa_original: the original code's online method; asa_paper_method: asa_original
# with the paper's empirical null and every window counted), the new skill of asa_original
# trained for the full 500 iterations. Part 2, as the paper ran it (-0.05 per low-level step).
# Part 3, the option-critic agent with and without the shared block; HiPPO.
name: reproduction_maze_bot
seeds: [0, 1, 2, 3, 4, 5, 6, 7]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return, termination_rate, avg_episode_length,
          policy_entropy]
final_window: 5
band: [5, 95]                 # the paper's Maze-bot plots
conditions:
  # -- 1. well-posed
  - name: asa
    spec: maze_bot.yaml
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
  - name: base
    spec: maze_bot_base.yaml
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15]
  - name: asa_original
    spec: maze_bot.yaml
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
    spec: maze_bot.yaml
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
  - name: ideal               # the suite's ideal: a hand-made right turn (3 steps)
    spec: maze_bot_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad                 # random wheel commands
    spec: maze_bot_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  - name: ideal_original
    spec: maze_bot_base.yaml
    overrides: &original_reference
      detector: {min_count: 10, null_model: uniform, drop_last_step: true, max_duration: null}
      integrator: {kind: subpath_avg}
    reference_skill: {name: ideal, at_iteration: asa_original}
  - name: bad_original
    spec: maze_bot_base.yaml
    overrides: *original_reference
    reference_skill: {name: bad, at_iteration: asa_original}
  # Fig. 3b: asa_original's skill added by hand
  - name: original_at_10
    spec: maze_bot.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [10]}}
  - name: original_at_40
    spec: maze_bot.yaml
    overrides: {<<: *original, decision_rule: {kind: manual, iterations: [40]}}
  # -- 2. as the paper ran it (penalty per low-level step); reference skills at iteration 20
  - name: paper_base
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
  - name: paper_asa
    spec: maze_bot.yaml
    overrides: {env: {penalty_per: low_level_step}}
  - name: paper_asa_original
    spec: maze_bot.yaml
    overrides: {<<: *original, env: {penalty_per: low_level_step}}
  - name: paper_sllls         # the original's Maze-bot ideal: a skill trained (asa_original's
    spec: maze_bot.yaml       # training) for [forward, left, left, left, forward] at iteration 20
    overrides:
      <<: *original
      env: {penalty_per: low_level_step}
      detector: {min_count: 1, min_f_score: 0.0, null_model: uniform, drop_last_step: true,
                 max_duration: null}
      decision_rule: {kind: manual, iterations: [20], skills: [0, 1, 1, 1, 0]}
  - name: paper_right_turn    # the hand-made right turn
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: ideal, at_iteration: 20}
  - name: paper_bad
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: bad, at_iteration: 20}
  - name: paper_stall         # both wheels 0 for one step
    spec: maze_bot_base.yaml
    overrides: {env: {penalty_per: low_level_step}}
    reference_skill: {name: stall, at_iteration: 20}
  # -- 3. option-critic (well-posed), HiPPO
  - name: oc_asa
    spec: maze_bot_option_critic.yaml
  - name: oc_base
    spec: maze_bot_option_critic.yaml
    overrides: {decision_rule: {kind: never}}
  - name: hippo
    spec: maze_bot_hippo.yaml
    seeds: [0, 1, 2, 3]
hypotheses:                   # results/PREREGISTRATION.md; answered in summary.md
  - {name: H2, condition: asa, over: base, seeds: [8, 9, 10, 11, 12, 13, 14, 15]}
  - {name: H3-maze, condition: asa_original, over: base, seeds: [0, 1, 2, 3, 4, 5, 6, 7]}
quality:
  - {asa: asa, ideal: ideal, bad: bad}
  - {asa: asa_original, ideal: ideal_original, bad: bad_original}
  - {asa: paper_asa_original, ideal: paper_sllls, bad: paper_bad, also: [paper_asa]}
  - {asa: paper_sllls, ideal: paper_right_turn, bad: paper_bad}
gains:
  - {condition: asa, over: base}               # H2 (seeds 8-15), and on all 16 seeds
  - {condition: asa_original, over: base}      # H3
  - {condition: asa_paper_method, over: base}
  - {condition: asa_original, over: asa_paper_method}
  - {condition: asa, over: asa_original}
  - {condition: ideal, over: base}
  - {condition: original_at_10, over: base}
  - {condition: original_at_40, over: base}
  - {condition: paper_asa, over: paper_base}
  - {condition: paper_asa_original, over: paper_base}
  - {condition: paper_sllls, over: paper_base}
  - {condition: paper_right_turn, over: paper_base}
  - {condition: paper_stall, over: paper_base}
  - {condition: oc_asa, over: oc_base}
  - {condition: asa, over: hippo}
figures:
  - {name: fig3a, conditions: [base, asa_original, asa, hippo]}
  - {name: fig3b, conditions: [base, original_at_10, original_at_40, asa_original]}
  - {name: fig4, conditions: [ideal, asa, bad], common_seeds: true}
  - {name: fig4_original, conditions: [ideal_original, asa_original, bad_original],
     common_seeds: true}
  - {name: paper_setting, conditions: [paper_base, paper_asa, paper_asa_original, paper_sllls,
                                       paper_right_turn, paper_bad, paper_stall]}
  - {name: option_critic, conditions: [oc_base, oc_asa]}
