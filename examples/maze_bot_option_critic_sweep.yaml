# The short sweep behind the A2C settings of maze_bot_option_critic.yaml: the option-critic
# agent without ASA, seed 0, 30 iterations, one adapter setting changed per condition. It was
# run on the earlier three-skill set (forward, backward, turn left) and the lockstep sampler.
#   asa experiment examples/maze_bot_option_critic_sweep.yaml
name: maze_bot_option_critic_sweep
# results: asa experiment examples/maze_bot_option_critic_sweep.yaml --out results/maze_bot_option_critic_sweep
#   (superseded: its runs are kept in commit f5dd1da, see results/README.md)
seeds: [0]
workers: 2
metrics: [avg_discounted_return, avg_return]
final_window: 5
overrides:
  budget: {iterations: 30}
  decision_rule: {kind: never}
  env: {skills: [forward, backward, turn_left]}   # the skill set the sweep was run with
conditions:
  - name: defaults            # the adapter's defaults: lr 1e-3, Q - V advantages, entropy 0.01
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: q_minus_v, entropy_coef: 0.01}
  - name: normalized          # defaults + standardised advantages
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: q_minus_v, entropy_coef: 0.01, normalize_advantage: true}
  - name: normalized_lr3e-3 
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.003, advantage: q_minus_v, entropy_coef: 0.01, normalize_advantage: true}
  - name: lr3e-3_ent1e-3    
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.003, advantage: q_minus_v, entropy_coef: 0.001}
  - name: gae_normalized    
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.001, advantage: gae, entropy_coef: 0.01, normalize_advantage: true}
  - name: epsilon_greedy      # epsilon-greedy over Q, 0.3 -> 0.05 in 50 iterations
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.003, option_policy: epsilon_greedy, epsilon: 0.3, epsilon_final: 0.05,
                epsilon_decay_iterations: 50}
  - name: lr1e-2_ent1e-3    
    spec: maze_bot_option_critic.yaml
    overrides:
      adapter: {lr: 0.01, advantage: q_minus_v, entropy_coef: 0.001}
  - name: gae_lr3e-3_ent0     # the example's settings
    spec: maze_bot_option_critic.yaml
