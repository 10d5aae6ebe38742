# Issue 32, item 4, Maze-bot (well-posed: -0.05 per decision), pre-registered with
# examples/beyond_coin_gatherer_experiment.yaml (results/beyond/PREREGISTRATION.md). Of this file and
# examples/beyond_maze_bot_pseudo_rehearsal_experiment.yaml only the one the rule picks runs: the condition with the
# larger mean paired gain over asa on Coin-gatherer (avg_discounted_return, seeds 200-207).
#   bash examples/run_at_commit.sh COMMIT examples/beyond_maze_bot_max_skills_3_experiment.yaml results/beyond/maze_bot
name: beyond_maze_bot
seeds: [200, 201, 202, 203, 204, 205, 206, 207]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return, added_skill_share]
final_window: 5
band: [5, 95]
conditions:
  - name: asa
    spec: maze_bot.yaml
  - name: max_skills_3
    spec: maze_bot.yaml
    overrides: {decision_rule: {max_skills: 3}}
hypotheses:
  - {name: P3, condition: max_skills_3, over: asa}
gains:
  - {condition: max_skills_3, over: asa}
figures:
  - {name: beyond, conditions: [asa, max_skills_3]}
