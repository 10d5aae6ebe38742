"""Integrators: grow a categorical high-level head by one output unit for a new skill.

The high-level policy ends in a linear head ``logits = W f + b`` with ``W`` of shape ``(n, h)``
(one row per skill) and ``b`` of shape ``(n,)``. Integrating skill ``n`` appends one row and
one bias entry; rows ``0..n-1`` are copied bit for bit, so the old skills keep their relative
probabilities (softmax ratios depend only on logit differences among them). What differs
between integrators is the *warm start* of the new row:

====================  ===========================================================================
kind                  new row ``w_new``, bias ``b_new``
====================  ===========================================================================
random                fresh row like ``torch.nn.Linear``'s default init (or matched to the old
                      rows' statistics), bias = mean of the old biases
random_biased         as ``random``, bias = max of the old biases + ``bonus`` (explore it early)
start_obs_avg         average of the old rows weighted by how often the policy chose each skill
                      at the candidate's start states, bias lifted so the new skill is at least
                      as likely there as the average old skill
subpath_avg           mean of the rows of the skills in the candidate sequence
subpath_smooth_avg    weighted mean, position ``j`` of the sequence weighted ``decay**j``
subpath_first         row of the sequence's first skill (optionally plus small noise)
pseudo_rehearsal      one of the above, then fitted so that the new skill takes ``far_share`` of
                      the probability at the batch's other states (the old skills keep the rest)
                      and ``prior_share`` at the start states (its own module,
                      :mod:`asa_plugin.integration.pseudo_rehearsal`, with the maths)
====================  ===========================================================================

:func:`grow_linear_head` applies an integrator to a ``torch.nn.Linear`` and swaps the grown
parameters into an existing optimizer (:func:`grow_optimizer_state`), so training continues
with the old Adam moments.
"""

from __future__ import annotations

import math
from typing import Literal

import torch

from asa_plugin.contracts.protocols import IntegrationContext

# the params models live in a module without torch (the registry imports only that one)
from asa_plugin.integration.params import (  # noqa: F401  (re-exported)
    INTEGRATOR_PARAMS,
    RandomBiasedParams,
    RandomParams,
    SubpathFirstParams,
    SubpathSmoothAvgParams,
)


def _generator(context: IntegrationContext | None) -> torch.Generator:
    gen = getattr(context, "generator", None)
    if gen is None:
        gen = torch.Generator().manual_seed(0)
    return gen


def _skill_weights_from_sequence(
    skills: tuple[int, ...], position_weights: torch.Tensor, n: int, where: str
) -> torch.Tensor:
    """Sum ``position_weights`` per skill index, normalised to 1, shape ``(n,)``."""
    if len(skills) == 0:
        raise ValueError(f"{where}: the candidate has an empty skill sequence")
    idx = torch.as_tensor(list(skills), dtype=torch.int64)
    if idx.min() < 0 or idx.max() >= n:
        raise ValueError(
            f"{where}: candidate skills {list(skills)} refer to skills outside the head's "
            f"{n} outputs; integrate with the head the candidate was detected for"
        )
    weights = torch.zeros(n, dtype=torch.float64)
    weights.index_add_(0, idx, position_weights.to(torch.float64))
    return weights / weights.sum()


class HeadIntegrator:
    """Base class: subclasses choose the new unit's row and bias in :meth:`new_unit`.

    ``__call__(weight (n, h), bias (n,) or None, context)`` returns ``(weight (n+1, h),
    bias (n+1,) or None)``, detached, same dtype and device, old rows unchanged.
    """

    def new_unit(
        self, weight: torch.Tensor, bias: torch.Tensor, context: IntegrationContext
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The new row ``(h,)`` and bias ``()`` in float64 on the CPU."""
        raise NotImplementedError

    def __call__(
        self,
        weight: torch.Tensor,
        bias: torch.Tensor | None,
        context: IntegrationContext,
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        weight = torch.as_tensor(weight).detach()
        if weight.ndim != 2 or weight.shape[0] == 0:
            raise ValueError(
                f"{type(self).__name__}: weight must have shape (n_skills >= 1, h), got "
                f"{tuple(weight.shape)}"
            )
        n = weight.shape[0]
        old_bias = None if bias is None else torch.as_tensor(bias).detach()
        if old_bias is not None and old_bias.shape != (n,):
            raise ValueError(
                f"{type(self).__name__}: bias must have shape ({n},) to match weight, got "
                f"{tuple(old_bias.shape)}"
            )
        w64 = weight.to("cpu", torch.float64)
        b64 = (
            torch.zeros(n, dtype=torch.float64)
            if old_bias is None
            else old_bias.to("cpu", torch.float64)
        )
        row, b_new = self.new_unit(w64, b64, context)
        row = row.to(weight.device, weight.dtype).reshape(1, -1)
        new_weight = torch.cat([weight, row], dim=0)
        if old_bias is None:
            return new_weight, None
        b_new = b_new.to(old_bias.device, old_bias.dtype).reshape(1)
        return new_weight, torch.cat([old_bias, b_new], dim=0)

    def __repr__(self) -> str:
        return f"{type(self).__name__}()"


# -- random -------------------------------------------------------------------------------------


def _random_row(weight: torch.Tensor, init: str, gen: torch.Generator) -> torch.Tensor:
    h = weight.shape[1]
    if init == "default":
        bound = 1.0 / math.sqrt(h) if h > 0 else 0.0
        return (torch.rand(h, generator=gen, dtype=torch.float64) * 2 - 1) * bound
    if init == "match":
        std = weight.std(unbiased=False) if weight.numel() > 1 else weight.new_zeros(())
        return weight.mean() + std * torch.randn(h, generator=gen, dtype=torch.float64)
    raise ValueError(f"random integrator: init must be 'default' or 'match', not {init!r}")


class RandomIntegrator(HeadIntegrator):
    """Fresh random row; bias = mean of the old biases (the new skill starts 'typical')."""

    def __init__(self, init: Literal["default", "match"] = "default"):
        if init not in ("default", "match"):
            raise ValueError(f"random integrator: init must be 'default' or 'match', not {init!r}")
        self.init = init

    def new_unit(self, weight, bias, context):
        return _random_row(weight, self.init, _generator(context)), bias.mean()

    def __repr__(self) -> str:
        return f"RandomIntegrator(init={self.init!r})"


class RandomBiasedIntegrator(RandomIntegrator):
    """Fresh random row; bias = ``max(old biases) + bonus`` to encourage trying the new skill."""

    def __init__(self, init: Literal["default", "match"] = "default", bonus: float = 1.0):
        super().__init__(init)
        if not float(bonus) >= 0:
            raise ValueError(f"random_biased: bonus must be >= 0, not {bonus}")
        self.bonus = float(bonus)

    def new_unit(self, weight, bias, context):
        row = _random_row(weight, self.init, _generator(context))
        return row, bias.max() + self.bonus

    def __repr__(self) -> str:
        return f"RandomBiasedIntegrator(init={self.init!r}, bonus={self.bonus})"


# -- start_obs_avg ------------------------------------------------------------------------------


class StartObsAvgIntegrator(HeadIntegrator):
    """Imitate what the policy did at the candidate's start states.

    With the head's features ``f_j`` at the start observations (``context.start_features``,
    shape ``(count, h)``), old logits ``l_j = W f_j + b`` and probabilities ``p_j =
    softmax(l_j)``:

    1. ``p_bar = mean_j p_j`` is how often each old skill was chosen there; the new unit is
       their weighted average ``w_new = p_bar @ W``, ``b = p_bar @ b``, so its logit at ``f_j``
       is ``p_bar . l_j`` (dominated by the skills the policy preferred there).
    2. The bias is then lifted by ``delta = max(0, max_j [log mean_i exp(l_ji) - p_bar . l_j])``,
       the smallest shift for which the new skill's probability at *every* start feature is at
       least that of the average old skill (``p_new >= (1 - p_new) / n`` iff
       ``exp(l_new) >= mean_i exp(l_i)``). ``delta`` is at most the spread of the old logits,
       and 0 for a single start state (``p . l = logsumexp(l) - H(p) >= log mean exp(l)``).
    """

    def new_unit(self, weight, bias, context):
        features = getattr(context, "start_features", None)
        if features is None:
            raise ValueError(
                "start_obs_avg needs context.start_features: the head's input features at the "
                "candidate's start observations, shape (count, h); the adapter must compute them "
                "(or choose another integrator, e.g. subpath_avg)"
            )
        feats = torch.as_tensor(features).detach().to("cpu", torch.float64)
        if feats.ndim == 1:
            feats = feats[None, :]
        if feats.ndim != 2 or feats.shape[1] != weight.shape[1] or feats.shape[0] == 0:
            raise ValueError(
                f"start_obs_avg: start_features must have shape (count >= 1, {weight.shape[1]}), "
                f"got {tuple(feats.shape)}"
            )
        logits = feats @ weight.T + bias
        p_bar = torch.softmax(logits, dim=1).mean(dim=0)
        row = p_bar @ weight
        new_logits = logits @ p_bar
        log_mean_exp = torch.logsumexp(logits, dim=1) - math.log(weight.shape[0])
        delta = torch.clamp((log_mean_exp - new_logits).max(), min=0.0)
        return row, p_bar @ bias + delta


# -- subpath-based ------------------------------------------------------------------------------


class SubpathAvgIntegrator(HeadIntegrator):
    """Mean of the rows (and biases) of the skills in the candidate sequence, with repetition."""

    def new_unit(self, weight, bias, context):
        skills = tuple(context.candidate.skills)
        mix = _skill_weights_from_sequence(
            skills, torch.ones(len(skills)), weight.shape[0], "subpath_avg"
        )
        return mix @ weight, mix @ bias


class SubpathSmoothAvgIntegrator(HeadIntegrator):
    """Weighted mean of the sequence's rows: position ``j`` has weight ``decay**j``.

    With the default ``decay = 0.5`` a length-3 sequence weighs its skills 4/7, 2/7, 1/7: the
    new skill starts closest to the skill the policy picks first where the sequence begins, and
    the later skills only tilt it.
    """

    def __init__(self, decay: float = 0.5):
        if not 0 < float(decay) <= 1:
            raise ValueError(f"subpath_smooth_avg: decay must be in (0, 1], not {decay}")
        self.decay = float(decay)

    def new_unit(self, weight, bias, context):
        skills = tuple(context.candidate.skills)
        positions = torch.arange(len(skills), dtype=torch.float64)
        mix = _skill_weights_from_sequence(
            skills, self.decay**positions, weight.shape[0], "subpath_smooth_avg"
        )
        return mix @ weight, mix @ bias

    def __repr__(self) -> str:
        return f"SubpathSmoothAvgIntegrator(decay={self.decay})"


class SubpathFirstIntegrator(HeadIntegrator):
    """Copy of the row and bias of the sequence's first skill (plus optional noise).

    An exact copy is fine for policy-gradient learners: the two units receive different
    gradients as soon as one of them is sampled, so they do not stay tied.
    """

    def __init__(self, noise: float = 0.0):
        if not float(noise) >= 0:
            raise ValueError(f"subpath_first: noise must be >= 0, not {noise}")
        self.noise = float(noise)

    def new_unit(self, weight, bias, context):
        skills = tuple(context.candidate.skills)
        first = _skill_weights_from_sequence(
            skills[:1], torch.ones(1), weight.shape[0], "subpath_first"
        ).argmax()
        row, b = weight[first].clone(), bias[first].clone()
        if self.noise > 0:
            gen = _generator(context)
            row = row + self.noise * torch.randn(row.shape, generator=gen, dtype=torch.float64)
            b = b + self.noise * torch.randn((), generator=gen, dtype=torch.float64)
        return row, b

    def __repr__(self) -> str:
        return f"SubpathFirstIntegrator(noise={self.noise})"


#: kind -> integrator class (built as ``cls(**params)``)
INTEGRATORS: dict[str, type[HeadIntegrator]] = {
    "random": RandomIntegrator,
    "random_biased": RandomBiasedIntegrator,
    "start_obs_avg": StartObsAvgIntegrator,
    "subpath_avg": SubpathAvgIntegrator,
    "subpath_smooth_avg": SubpathSmoothAvgIntegrator,
    "subpath_first": SubpathFirstIntegrator,
}


# -- growing modules and optimizer state --------------------------------------------------------


def grow_optimizer_state(
    optimizer: torch.optim.Optimizer,
    old_param: torch.Tensor,
    new_param: torch.Tensor,
    rows_added: int = 1,
    dim: int = 0,
) -> None:
    """Replace ``old_param`` by the grown ``new_param`` inside ``optimizer``, in place.

    ``new_param`` must equal ``old_param``'s shape except ``rows_added`` more entries at the
    end of dimension ``dim`` (``dim=0``: new rows, e.g. a new output unit; ``dim=1``: new
    columns, e.g. a new latent input). The parameter is swapped in its param group, and every
    per-parameter state tensor of the old shape (Adam ``exp_avg``, ``exp_avg_sq``,
    ``max_exp_avg_sq``, SGD ``momentum_buffer`` ...) is padded with zeros for the new entries;
    the rest (Adam ``step``) is kept. Old entries' moments are preserved exactly.
    """
    old_shape, new_shape = tuple(old_param.shape), tuple(new_param.shape)
    expected = list(old_shape)
    if not -len(old_shape) <= dim < len(old_shape):
        raise ValueError(f"grow_optimizer_state: dim={dim} out of range for shape {old_shape}")
    expected[dim] += int(rows_added)
    if tuple(expected) != new_shape:
        raise ValueError(
            f"grow_optimizer_state: new_param has shape {new_shape}, expected {tuple(expected)} "
            f"(old shape {old_shape} grown by rows_added={rows_added} along dim={dim})"
        )
    found = False
    for group in optimizer.param_groups:
        for i, p in enumerate(group["params"]):
            if p is old_param:
                group["params"][i] = new_param
                found = True
    if not found:
        raise ValueError(
            "grow_optimizer_state: old_param is not among the optimizer's parameters; pass the "
            "exact tensor object the optimizer was built with"
        )
    state = optimizer.state.pop(old_param, None)
    if not state:
        return
    grown = {}
    for key, value in state.items():
        if torch.is_tensor(value) and tuple(value.shape) == old_shape:
            pad_shape = list(old_shape)
            pad_shape[dim] = int(rows_added)
            pad = torch.zeros(pad_shape, dtype=value.dtype, device=value.device)
            grown[key] = torch.cat([value, pad], dim=dim)
        else:
            grown[key] = value.clone() if torch.is_tensor(value) else value
    optimizer.state[new_param] = grown


def check_grown_head(integrator: object, result: object,
                     linear: torch.nn.Linear) -> tuple[torch.Tensor, torch.Tensor | None]:
    """An integrator's ``(weight, bias)`` for ``linear`` grown by one unit, checked where it
    enters the host: a pair of float tensors of shapes ``(n + 1, h)`` and ``(n + 1,)`` (bias
    ``None`` when the head has none), finite (the new row and any old row). Anything else raises
    :class:`~asa_plugin.contracts.boundary.PluginOutputError` naming the integrator, instead of a torch
    error when the head is copied, or NaN weights that every later update and checkpoint
    would carry."""
    from asa_plugin.contracts.boundary import PluginOutputError, describe

    who = f"the integrator {describe(integrator)}"
    n, h = linear.out_features, linear.in_features
    bias_shape = "None" if linear.bias is None else f"({n + 1},)"
    fix = (f"an integrator must return (weight (n + 1, h), bias (n + 1,) or None) as float "
           f"tensors, here ({n + 1}, {h}) and {bias_shape}, finite, the old rows unchanged "
           "(see asa_plugin.integration.integrators.HeadIntegrator)")
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        what = (f"a {type(result).__name__} of {len(result)}" if isinstance(result, (tuple, list))
                else f"{type(result).__name__} {result!r:.60}")
        raise PluginOutputError(f"{who} returned {what}; {fix}", "integrator")
    weight, bias = result
    wanted = {"weight": (weight, (n + 1, h))}
    if linear.bias is None:
        if bias is not None:
            raise PluginOutputError(f"{who} returned a bias for a head without one; {fix}",
                                    "integrator")
    else:
        wanted["bias"] = (bias, (n + 1,))
    for name, (value, shape) in wanted.items():
        if not torch.is_tensor(value) or not value.is_floating_point():
            what = (f"a {value.dtype} tensor" if torch.is_tensor(value)
                    else f"{type(value).__name__}")
            raise PluginOutputError(f"{who} returned {what} as the {name}; {fix}", "integrator")
        if tuple(value.shape) != shape:
            raise PluginOutputError(f"{who} returned a {name} of shape {tuple(value.shape)}, "
                                    f"expected {shape}; {fix}", "integrator")
        finite = torch.isfinite(value)
        if bool(finite.all()):
            continue
        # the new row first (what an integrator computes), then any old one it changed: a NaN
        # there would be in every later update and checkpoint just the same
        rows = finite.reshape(n + 1, -1).all(dim=1)
        row = n if not bool(rows[n]) else int(torch.nonzero(~rows)[0])
        bad = value[row].reshape(-1)[~finite[row].reshape(-1)]
        if row == n:
            what = (f"a new {'row' if name == 'weight' else 'bias'} with {bad.numel()} "
                    "non-finite value(s)")
        else:
            what = (f"a {name} with {int((~finite).sum())} non-finite value(s) in "
                    f"{'row' if name == 'weight' else 'entry'} {row}, an old unit")
        raise PluginOutputError(f"{who} returned {what} ({float(bad[0])}); {fix}", "integrator")
    return weight, bias


def grow_linear_head(
    linear: torch.nn.Linear,
    integrator: HeadIntegrator,
    context: IntegrationContext,
    optimizer: torch.optim.Optimizer | None = None,
) -> torch.nn.Linear:
    """A new ``Linear`` with one more output unit, warm-started by ``integrator``.

    The old units' parameters are copied exactly. When ``optimizer`` is given, the new weight
    and bias replace the old ones in it (with their state grown by
    :func:`grow_optimizer_state`), so the same optimizer keeps training the grown head.
    """
    if not isinstance(linear, torch.nn.Linear):
        raise TypeError(f"grow_linear_head expects a torch.nn.Linear, got {type(linear).__name__}")
    with torch.no_grad():
        weight, bias = check_grown_head(integrator, integrator(linear.weight, linear.bias, context),
                                        linear)
    grown = torch.nn.Linear(
        linear.in_features,
        linear.out_features + 1,
        bias=linear.bias is not None,
        device=linear.weight.device,
        dtype=linear.weight.dtype,
    )
    with torch.no_grad():
        grown.weight.copy_(weight)
        if bias is not None:
            grown.bias.copy_(bias)
    grown.train(linear.training)
    grown.weight.requires_grad_(linear.weight.requires_grad)
    if linear.bias is not None:
        grown.bias.requires_grad_(linear.bias.requires_grad)
    if optimizer is not None:
        grow_optimizer_state(optimizer, linear.weight, grown.weight, rows_added=1, dim=0)
        if linear.bias is not None:
            grow_optimizer_state(optimizer, linear.bias, grown.bias, rows_added=1, dim=0)
    return grown
