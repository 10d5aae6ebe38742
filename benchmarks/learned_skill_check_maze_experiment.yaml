# Learning check of the skill factory's fast TRPO update on Maze-bot, committed before it ran.
# results/learned_skill_check/ adopted the fast update (fisher analytic, fvp_sub_sampling 5,
# critic_fit lbfgs, critic_steps 10) as the skill factory's default on Coin-gatherer, whose
# skills have a Discrete action. Maze-bot's skills act with a MultiDiscrete action (two wheel
# commands in {-1, 0, 1}), whose analytic Fisher product was added with that default (exact:
# tests/test_trpo.py compares it with the autograd product); this check asks whether Maze-bot's
# new skill trains as well with it. Maze-bot with the full ASA stack (examples/maze_bot.yaml,
# paper budget), seeds 100-102 (no ASA comparison evaluates on them), both conditions on one
# commit; on a seed both runs are identical until the decision.
# Rule, the same as Coin-gatherer's: the fast update stays the default for Maze-bot's skills
# only if (a) on every seed with a skill, the skill's final training success rate (the last
# row of the skill_added event's curve) is at least sb3-contrib's minus 0.05, and (b) the mean
# final avg_discounted_return (mean of the last 10 iterations) is at least sb3-contrib's minus
# 0.2. Otherwise examples/maze_bot.yaml names sb3-contrib's update and the README says why.
#   asa experiment benchmarks/learned_skill_check_maze_experiment.yaml --out results/learned_skill_check_maze
name: learned_skill_check_maze
seeds: [100, 101, 102]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return, termination_rate]
final_window: 10
conditions:
  - name: asa
    spec: ../examples/maze_bot.yaml
  - name: asa_sb3_skill_update
    spec: ../examples/maze_bot.yaml
    overrides:
      skill_training: {fisher: autograd, fvp_sub_sampling: 1, critic_fit: minibatch}
