# Learning checks of two speed changes of issue 27 that concern the new skill, committed before
# they ran. Coin-gatherer with the full ASA stack (examples/coin_gatherer.yaml), paper budget,
# seeds 100-102 (no ASA comparison evaluates on them: the reproduction grid uses 0-15), all
# three conditions on one commit. On a seed, the three runs are identical until the decision
# (neither change acts before a skill is added), so each comparison is paired on the same
# candidate.
#
# 1. Compiled learned skills (skill_training.compiled_run, default true since it landed): the
#    trained skill runs each execution to its end in one compiled call instead of being ticked.
#    Same transitions up to float32 near-ties, but the no-wait sampler's later episodes start
#    in another order, so runs are equally good rather than identical. Holds if the mean final
#    avg_discounted_return (mean of the last 10 iterations) of `asa` is within 0.2 of
#    `asa_ticked`'s and no seed differs by more than 1.0.
# 2. The fast TRPO update for the skill factory (skill_training: fisher analytic,
#    fvp_sub_sampling 5, critic_fit lbfgs, critic_steps 10; default off). It becomes the
#    factory's default only if, against `asa` (sb3-contrib's update), (a) on every seed the
#    skill's final training success rate (the last row of the skill_added event's curve) is at
#    least sb3-contrib's minus 0.05, and (b) the mean final avg_discounted_return is at least
#    `asa`'s minus 0.2. Otherwise it stays an option. Three seeds are fewer than the eight of
#    the high level's check (results/trpo_check/); the rule is strict per seed for that reason.
#   asa experiment benchmarks/learned_skill_check_experiment.yaml --out results/learned_skill_check
name: learned_skill_check
seeds: [100, 101, 102]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return]
final_window: 10
conditions:
  - name: asa
    spec: ../examples/coin_gatherer.yaml
  - name: asa_ticked
    spec: ../examples/coin_gatherer.yaml
    overrides:
      skill_training: {compiled_run: false}
  - name: asa_fast_skill_update
    spec: ../examples/coin_gatherer.yaml
    overrides:
      skill_training: {fisher: analytic, fvp_sub_sampling: 5, critic_fit: lbfgs, critic_steps: 10}
