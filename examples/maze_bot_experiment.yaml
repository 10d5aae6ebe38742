# The paper's Maze-bot experiments: on the options agent (TRPO) base run vs ASA and the
# skill-quality comparison (ASA's skill vs the ideal turn-right and a bad random skill, added
# at the iteration ASA chose in the same seed); on the fixed-duration option-critic agent, the
# same agent with and without ASA (oc_base, oc_asa); HiPPO alone and with ASA (hippo,
# hippo_asa).
#   asa experiment examples/maze_bot_experiment.yaml
name: maze_bot
output_dir: results/maze_bot
seeds: [0, 1, 2, 3, 4]              # results/ has seeds 3 and 4 for asa, base, ideal and bad only
workers: 2
metrics: [avg_discounted_return, avg_return]
final_window: 5
conditions:
  - name: asa                 # listed first: ideal and bad wait for its decision iteration
    spec: maze_bot.yaml
  - name: base
    spec: maze_bot_base.yaml
  - name: ideal
    spec: maze_bot_base.yaml
    reference_skill: {name: ideal, at_iteration: asa}
  - name: bad
    spec: maze_bot_base.yaml
    reference_skill: {name: bad, at_iteration: asa}
  - name: oc_asa
    spec: maze_bot_option_critic.yaml
  - name: oc_base
    spec: maze_bot_option_critic.yaml
    overrides: {decision_rule: {kind: never}}
  # ASA as first run here: continuous wheel commands, no duration limit in the detector, the
  # new skill learned by RL alone from LIDAR (see results/maze_bot/README.md)
  - name: asa_rl
    spec: maze_bot.yaml
    overrides:
      env: {discrete_actions: false}
      detector: {max_duration: null}
      skill_training: {time_feature: false, warm_start: none, keep_best: false}
  - name: asa_rl_eps05        # the same with a 5x larger end region (reward and stop eps 0.5)
    spec: maze_bot.yaml
    overrides:
      env: {discrete_actions: false}
      detector: {max_duration: null}
      skill_training: {time_feature: false, warm_start: none, keep_best: false}
      reward: {eps: 0.5}
      stop_function: {eps: 0.5}
  - name: ideal_rl
    spec: maze_bot_base.yaml
    overrides: {env: {discrete_actions: false}}
    reference_skill: {name: ideal, at_iteration: asa_rl}
  - name: bad_rl
    spec: maze_bot_base.yaml
    overrides: {env: {discrete_actions: false}}
    reference_skill: {name: bad, at_iteration: asa_rl}
  # the option-critic agent with the adapter's default A2C settings (the first round here)
  - name: oc_asa_a2c_default
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: q_minus_v, entropy_coef: 0.01}
  - name: oc_base_a2c_default
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: q_minus_v, entropy_coef: 0.01}
      decision_rule: {kind: never}
  - name: oc_asa_rl           # and with ASA's first-round skill settings
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: q_minus_v, entropy_coef: 0.01}
      env: {discrete_actions: false}
      detector: {max_duration: null}
      skill_training: {time_feature: false, warm_start: none, keep_best: false}
  - name: hippo               # HiPPO from scratch (the paper's state-of-the-art comparison)
    spec: maze_bot_hippo.yaml
  - name: hippo_asa           # ASA on top of HiPPO
    spec: maze_bot_hippo_asa.yaml
quality: {asa: asa, ideal: ideal, bad: bad}
figures:                      # extra plots <name>_<metric>.png next to the all-conditions one
  - {name: overall, conditions: [base, asa, hippo]}          # the paper's Fig. 3a set
  - {name: skill_quality, conditions: [ideal, asa, bad]}
  - {name: skill_quality_rl, conditions: [ideal_rl, asa_rl, asa_rl_eps05, bad_rl]}
  - {name: option_critic, conditions: [oc_base, oc_asa]}
  - {name: option_critic_a2c_default, conditions: [oc_base_a2c_default, oc_asa_a2c_default, oc_asa_rl]}
  - {name: asa_vs_rl_only, conditions: [base, asa, asa_rl]}
  - {name: hippo_asa, conditions: [hippo, hippo_asa]}
