"""HiPPO-like baseline: latent skills and a manager trained jointly from scratch (a package).

Its modules: ``params`` (:class:`HippoParams`, pydantic only: the plugin registry imports it
without torch), ``networks`` (the manager, skill and value networks, their numpy copy for
sampling), ``distributions`` (draws from given random numbers), ``sampling`` (the rollout
over low-level ticks), ``update`` (GAE and the PPO epochs) and ``adapter``
(:class:`HippoAdapter`). The names below are importable from the package itself; importing it
(or ``params``) imports no torch, the first name used from the others does.

The adapter follows hierarchical proximal policy optimisation (HiPPO): a manager
``pi(z | s)`` picks a latent skill ``z`` (one-hot of ``latent_dim``) and commits to it for a
*random* period ``p ~ U{period_min, ..., period_max}`` (drawn anew at every decision); a single
skill network ``pi(a | s, z, tau)`` acts at every low-level step, where ``tau`` is the
normalised time remaining in the period, ``(p - c) / period_max`` after ``c`` steps.

Both levels are trained together with one clipped PPO loss on the approximate hierarchical
policy gradient, which treats the manager's latent as part of the skill's observation::

    L = mean_k clip_h(k) / average_period + mean_t clip_l(t) - entropy bonuses + vf_coef * L_V

``clip_h(k)`` is the clipped surrogate of the manager ratio ``pi(z_k | s_k) / pi_old`` at the
decision steps ``k``, ``clip_l(t)`` the one of the skill ratio ``pi(a_t | s_t, z, tau_t)`` at
every step. Dividing the manager mean by the average period (low-level steps per decision in
the batch) makes the two terms the per-step average of the paper's sum over one trajectory
(``sum_k + sum_t``). The baseline is ``V(s)`` or, with ``latent_dependent_baseline``,
``V(s, z, tau)`` for the skill term and its manager expectation ``sum_z pi(z|s) V(s, z, tau)``
for the manager term (both unbiased). Advantages are GAE over low-level steps.

Sampling runs ``num_envs`` copies of a :class:`~asa_plugin.contracts.protocols.VectorEnv` in lockstep:
per low-level tick one manager forward for the copies whose period ended, one skill-network
forward for every copy executing a latent and one ``env.step``. The forwards run in numpy on
float32 copies of the weights taken at the start of every rollout (``sampler: numpy``; the
torch modules themselves with ``sampler: torch``, the reference path); latents and actions are
drawn from the adapter's seeded numpy generator by inverting the categorical CDF at a uniform
(or adding ``std`` times a standard normal), so both paths turn the same random numbers into
the same samples. The value network is not needed to act: its values of the rollout's steps
are computed after it, in one batched forward of the same weights. Start and end states of the
decisions come from ``env.get_states(indices)`` when the env offers it (else ``get_state`` per
copy). ``train_iteration`` reports its wall-clock split (``time_sampling``, ``time_env_step``,
``time_update``, ``time_other``).

The PPO update computes what is constant over its epochs once (the flat tensors, the networks'
input ``[obs, tau, one_hot(z)]``, the advantages), permutes all of it once per epoch and
slices contiguous minibatches; its losses, minibatches, order of operations and so its
results are those of indexing minibatch by minibatch (bit-identical weights for the same
rollout; ``benchmarks/bench_hippo.py`` checks it against the earlier code). The networks run
through :func:`mlp_forward`, which applies tanh in place on each layer's output (the modules'
arithmetic, bit for bit). Most of an update is the tanh MLPs' arithmetic on every row in
every epoch; two params fields make it cheaper at the cost of float rounding, both off by
default so committed results stay reproducible: ``update_tanh: sigmoid`` (tanh as
``2 sigmoid(2x) - 1``, cheaper than this CPU build's ``torch.tanh``) and ``value_inputs:
distinct`` (``V`` evaluated once per distinct value input of the batch and gathered per row,
which pays when observations repeat, as Coin-gatherer's grid positions do).
``benchmarks/bench_hippo_update.py`` times them against the committed code.

ASA on HiPPO: ``HippoAdapter.add_skill`` appends a new latent index executed by the trained
skill (its stop function ends the execution instead of the period, capped at ``skill_cap``
low-level steps). The manager head grows by one row through
:func:`asa_plugin.adapter_kit.grow_head` (with the random integrator when there is no
candidate), and the skill network's (and a latent-dependent value network's) latent input
grows by one zero-initialised column, so the old latents behave exactly as before; the Adam
state is grown, not rebuilt.

Budget and metrics (so HiPPO is compared with the SMDP agents on equal terms):

* a *high-level step* is one manager decision (one latent executed for one period); episodes
  end when the env terminates or after ``horizon`` decisions (high-level horizon semantics);
* the budget of one iteration is ``low_level_steps_per_iteration`` primitive steps; when unset
  it is ``steps_per_iteration * (period_min + period_max) / 2``, i.e. the high-level budget of
  the other agents converted with HiPPO's mean period;
* ``avg_discounted_return`` discounts each decision's summed reward by ``gamma`` per decision
  (``sum_k gamma^k R_k``), the same metric the SMDP agents report per skill execution;
  training itself discounts per low-level step with ``low_level_gamma`` (default
  ``gamma ** (1 / mean period)``, so both horizons agree).
"""

from __future__ import annotations

import importlib
from typing import Any

from asa_plugin.adapters.hippo.params import HippoParams

#: the names the package gives from its modules, imported when first used (they need torch)
_FROM_MODULES = {
    "adapter": ("HippoAdapter", "CHECKPOINT_FILES", "PICKLED_FILE", "STATE_FILE",
                "WEIGHTS_FILE"),
    "distributions": ("ActionDistribution", "categorical_log_prob_entropy",
                      "categorical_sample", "categorical_sample_torch"),
    "networks": ("LatentConditioned", "LatentValue", "Manager", "NumpyMLP",
                 "ObservationScaler", "StateValue", "mlp_forward", "_SigmoidTanh"),
    "sampling": ("LatentRollout", "_NumpySampler", "_TorchSampler", "sample_periods",
                 "time_remaining"),
    "update": ("clipped_surrogate", "distinct_rows", "fill_values", "gae", "hippo_policy_loss",
               "ppo_update"),
}
_MODULE_OF = {name: module for module, names in _FROM_MODULES.items() for name in names}

__all__ = [
    "CHECKPOINT_FILES",
    "PICKLED_FILE",
    "STATE_FILE",
    "WEIGHTS_FILE",
    "ActionDistribution",
    "HippoAdapter",
    "HippoParams",
    "LatentConditioned",
    "LatentRollout",
    "LatentValue",
    "Manager",
    "NumpyMLP",
    "ObservationScaler",
    "StateValue",
    "categorical_log_prob_entropy",
    "categorical_sample",
    "categorical_sample_torch",
    "clipped_surrogate",
    "distinct_rows",
    "fill_values",
    "gae",
    "hippo_policy_loss",
    "mlp_forward",
    "ppo_update",
    "sample_periods",
    "time_remaining",
]


def __getattr__(name: str) -> Any:
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f"{__name__}.{module}"), name)
    globals()[name] = value
    return value
