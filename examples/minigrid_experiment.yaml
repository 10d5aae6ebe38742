# MiniGrid's DoorKey-8x8, base vs ASA on 5 seeds (pip install "asa-plugin[minigrid]").
# The question: on a third-party environment with hand-written options, does ASA find the
# missing option (walk to the goal) from the agent's own workaround, train it, and does the
# agent then reach the goal with fewer decisions (each costs 0.05) than without it?
# ASA detected and added the missing option on a seed when its run added a skill whose
# sequence ends with forward, turn_right, forward (its end is the goal tile, facing south:
# what the missing walk to the goal reaches; blocked forward steps before it are the agent's
# padding) and whose training reached that end in at least 90% of its episodes (the summary's
# success rate, events.jsonl's skill_added). The gain is avg_discounted_return over the last
# 10 iterations, ASA minus base, seed by seed. A tie or a loss is a result too.
# Seeds 10-14: the example's settings (decision cost, skill cap, option set) were chosen by
# looking at runs of seeds 0 and 1, so those seeds do not evaluate it.
#   asa experiment examples/minigrid_experiment.yaml --out results/minigrid
name: minigrid
seeds: [10, 11, 12, 13, 14]
workers: 2
order: seed                   # every condition of seed 0, then of seed 1, ...: whole seeds land
metrics: [avg_discounted_return, avg_return, avg_episode_length]
final_window: 10
conditions:
  - name: asa
    spec: minigrid.yaml
  - name: base
    spec: minigrid_base.yaml
gains:                        # paired, seed by seed, against the seed spread
  - {condition: asa, over: base}
