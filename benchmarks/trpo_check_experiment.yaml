# Learning check of the fast TRPO update (issue 27, item 1), committed before it ran.
#
# Question: does the Coin-gatherer base learn at least as well with the fast high-level update
# (analytic Fisher-vector products on every 5th sample, one L-BFGS fit of at most 10 iterations
# of the value function on the whole batch) as with sb3-contrib's update (the defaults so far:
# double-backward Fisher-vector products on the whole batch, 10 epochs x 20 minibatches Adam)?
# Both on this one commit, at the paper budget, on seeds 100-107: seeds no ASA comparison uses
# (the reproduction grid evaluates on seeds 0-15), so the learner is not chosen on the seeds
# that judge ASA.
#
# Rule, fixed before the runs: the fast update becomes the default when, over the 8 seeds,
#   (a) the number of seeds whose final avg_return (mean of the last 10 iterations) is >= 1
#       coin is at least the reference's, minus one, and
#   (b) the mean final avg_discounted_return is at least the reference's minus 0.2 (about 6% of
#       the base's 3.2), and the paired sign-flip test of fast < reference is not significant
#       (two-sided p >= 0.05 or the mean difference positive).
# Otherwise the defaults stay and the fast update stays an option.
#   asa experiment benchmarks/trpo_check_experiment.yaml --out results/trpo_check
name: trpo_check
seeds: [100, 101, 102, 103, 104, 105, 106, 107]
workers: 2
order: seed
metrics: [avg_discounted_return, avg_return]
final_window: 10
conditions:
  - name: base_sb3
    spec: ../examples/coin_gatherer_base.yaml
    overrides:
      adapter: {fisher: autograd, fvp_sub_sampling: 1, critic_fit: minibatch}
  - name: base_fast
    spec: ../examples/coin_gatherer_base.yaml
    overrides:
      adapter: {fisher: analytic, fvp_sub_sampling: 5, critic_fit: lbfgs, critic_steps: 10}
