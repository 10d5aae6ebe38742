"""Pseudo-rehearsal integration (``integrator: {kind: pseudo_rehearsal}``): the new output unit
fitted so that the old behaviour is kept where the new skill does not apply and the new skill
is preferred where the detected sequence started.

The paper names pseudo-rehearsal as the integration it did not try: train the grown policy on
pseudo-items labelled by the old policy, so that adding a unit does not make it forget. Here the
contract of every integrator already keeps rows ``0..n-1`` of the head bit for bit, so the old
skills' *relative* probabilities are kept exactly everywhere; what the new unit can still
change is how much probability it takes from them. The fit therefore moves only the new row and
bias, and this file follows the maths top to bottom.

Notation. The head's features ``f`` (its inputs, shape ``(h,)``), the old rows ``W (n, h)`` and
biases ``b (n,)``, the old logits ``l(f) = W f + b`` and policy ``p(f) = softmax(l(f))``. The
new unit ``theta = (w, c)`` has logit ``z(f) = w . f + c``; the grown policy is ``q(f) =
softmax(l(f), z(f))`` over ``n + 1`` skills.

0. **Warm start** ``theta_0``: the new row and bias of the ``init`` integrator (default
   ``start_obs_avg``).

1. **Items.** Pseudo-items ``x_1..x_K``, where the old behaviour is to be kept:
   ``pseudo_inputs: batch`` draws ``K = min(pseudo_items, N)`` of the ``N`` rows of
   ``context.pseudo_features`` (the head's features at the batch's decision states) without
   replacement; ``pseudo_inputs: gaussian`` draws ``K = pseudo_items`` features from
   ``N(mu, Sigma)``, the mean and covariance of those rows (the "stated pseudo-input
   distribution": it also covers features between and around the batch's states). Start items
   ``s_1..s_M``: ``context.start_features``, the features at the candidate's start states.

2. **Targets.** At a pseudo-item the old policy's probabilities with a small share ``eps``
   (``far_share``) for the new unit, ``t(x) = ((1 - eps) p(x), eps)``; at a start item the new
   unit's prior share ``pi`` (``prior_share``), ``t(s) = ((1 - pi) p(s), pi)``.

3. **Loss.** Cross-entropy of the grown softmax against the targets, the pseudo-items' mean
   weighted by ``lambda`` (``rehearsal_weight``)::

       J(theta) = lambda * mean_k H(t(x_k), q(x_k)) + mean_j H(t(s_j), q(s_j)),
       H(t, q) = - sum_i t_i log q_i.

4. **It is a logistic regression.** With ``L(f) = logsumexp(l(f))`` and ``u(f) = z(f) - L(f)``,
   ``log q_i = l_i - L - softplus(u)`` for an old skill and ``log q_new = u - softplus(u)``, so,
   as ``sum_i t_i = 1``::

       H(t, q) = - sum_i<n t_i l_i + (1 - t_new) L  +  softplus(u) - t_new u,

   where the first two terms do not depend on ``theta``. The new unit's share is ``q_new =
   sigmoid(u) = sigmoid(w . f + c - L(f))``: ``J`` is, up to a constant, the binary
   cross-entropy of that share against ``eps`` or ``pi``, a logistic regression with the
   per-item offset ``-L(f)``, convex in ``theta``. The old policy's labels ``p`` drop out:
   with the old rows fixed, the grown policy is ``q_i = (1 - q_new) p_i``, so the old skills
   keep their ratios exactly and move by at most ``|q_i - p_i| = q_new p_i <= q_new``; a
   pseudo-item fitted to ``q_new ~ eps`` keeps every old probability within ``eps`` there. The
   gradient is ``sum_items weight * (q_new - t_new) * (f, 1)``; at the minimum the weighted
   mean of the new share over all items equals that of the targets.

5. **Fit** ``theta`` from ``theta_0`` for ``epochs`` full-batch iterations: L-BFGS with a
   strong-Wolfe line search (the default; a convex problem in ``h + 1`` numbers), or Adam at
   ``learning_rate``, both in whitened features (centred, and scaled along the eigenvectors of
   the items' weighted covariance: the same minimiser, far better conditioned). Directions of
   feature space no item spans keep the warm start.
   When the features cannot tell the start states from the others (an early, barely trained
   high level), no row meets both targets; the minimum is a compromise that ``lambda`` tilts,
   and a warning gives the shares reached.

6. **The row's norm is bounded**: ``||w|| <= R`` (``max_row_norm``; ``"old"``, the default:
   ``R = max_i ||W_i||``, no steeper than the steepest old unit). Without it the targets are
   met exactly whenever any direction of feature space tells the start states apart, however
   little the features differ along it: a saturated unit that differs by ``delta`` at the start
   states takes a weight of about ``|logit(far_share)| / delta``. In the pre-registered
   Coin-gatherer comparison (``results/beyond/README.md``) the unbounded rows ended with norm
   260-14,000 against at most 1.7-2.8 for the old rows, and the high level's entropy stopped
   falling after the decision: a unit that steep makes the policy's output a step function of
   the hidden features, so small changes of them move the KL that bounds each update (the
   likely reason; not shown). The bounded problem is still convex; its minimum is that of
   ``J(theta) + alpha / 2 ||w||^2`` for the smallest ``alpha`` whose minimiser has ``||w|| <=
   R``, found by bisection on ``log alpha`` (the norm falls as ``alpha`` grows). The bound can
   leave the targets unmet: the warning above then says so.

Why ``prior_share`` 0.5 by default: the new skill is the most likely choice at a start state
iff ``q_new >= (1 - q_new) max_i p_i``, i.e. ``q_new >= max_i p_i / (1 + max_i p_i)``, which
is below 0.5 for every old policy and tends to 0.5 when the old policy was sure; 0.5 is so the
smallest share that makes the new skill preferred there whatever the policy did before, and it
leaves the other half to the old skills in case the new one is worse than the sequence it
replaces. ``1 / (n + 1)`` (as likely as the average old skill) is what ``start_obs_avg`` already
gives at its least favourable start state.

For a head that is not a softmax over skills (option-critic's Q head) the same fit treats the
outputs as logits, as ``start_obs_avg`` does. The last fit's shares are kept in
:attr:`PseudoRehearsalIntegrator.last_fit` for logs.
"""

from __future__ import annotations

import warnings

import torch

from asa_plugin.contracts.protocols import IntegrationContext
from asa_plugin.integration.integrators import INTEGRATORS, HeadIntegrator, _generator
from asa_plugin.integration.params import PseudoRehearsalParams  # also re-exported


def _features(context: IntegrationContext, name: str, h: int) -> torch.Tensor:
    """``context.<name>`` as a float64 CPU tensor of shape ``(count >= 1, h)``."""
    value = getattr(context, name, None)
    if value is None:
        what = ("the head's input features at a sample of the batch's decision states"
                if name == "pseudo_features" else
                "the head's input features at the candidate's start observations")
        raise ValueError(
            f"pseudo_rehearsal needs context.{name}: {what}, shape (count, {h}); the adapter "
            f"must pass them (asa_plugin.adapter_kit.grow_head(..., {name}=...)), or choose "
            "another integrator, e.g. start_obs_avg")
    feats = torch.as_tensor(value).detach().to("cpu", torch.float64)
    if feats.ndim == 1:
        feats = feats[None, :]
    if feats.ndim != 2 or feats.shape[1] != h or feats.shape[0] == 0:
        raise ValueError(f"pseudo_rehearsal: context.{name} must have shape (count >= 1, {h}), "
                         f"got {tuple(feats.shape)}")
    return feats


class PseudoRehearsalIntegrator(HeadIntegrator):
    """Fit the new unit: old shares kept at batch states, prior share at the start states."""

    def __init__(self, init: str = "start_obs_avg", prior_share: float = 0.5,
                 far_share: float = 0.001, rehearsal_weight: float = 1.0,
                 pseudo_items: int = 1024, pseudo_inputs: str = "batch",
                 optimizer: str = "lbfgs", epochs: int = 100, learning_rate: float = 0.05,
                 max_row_norm: float | str | None = "old"):
        params = PseudoRehearsalParams(
            init=init, prior_share=prior_share, far_share=far_share,
            rehearsal_weight=rehearsal_weight, pseudo_items=pseudo_items,
            pseudo_inputs=pseudo_inputs, optimizer=optimizer, epochs=epochs,
            learning_rate=learning_rate, max_row_norm=max_row_norm)
        self.params = params
        self.warm_start = INTEGRATORS[params.init]()
        self.last_fit: dict[str, float | None] = {}

    # 1. items ------------------------------------------------------------------------------

    def pseudo_items(self, features: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """``x_1..x_K`` from the batch's features: a sample of them, or Gaussian draws."""
        count = self.params.pseudo_items
        if self.params.pseudo_inputs == "batch":
            if features.shape[0] <= count:
                return features
            return features[torch.randperm(features.shape[0], generator=gen)[:count]]
        mu = features.mean(dim=0)
        centred = features - mu
        sigma = centred.T @ centred / features.shape[0]
        # Sigma^(1/2) from its eigendecomposition (a singular Sigma, e.g. saturated units, is fine)
        values, vectors = torch.linalg.eigh(sigma)
        root = vectors * values.clamp(min=0.0).sqrt()
        noise = torch.randn(count, features.shape[1], generator=gen, dtype=torch.float64)
        return mu + noise @ root.T

    # 3.-4. the loss as a weighted logistic regression ----------------------------------------

    @staticmethod
    def share_offset(weight: torch.Tensor, bias: torch.Tensor,
                     features: torch.Tensor) -> torch.Tensor:
        """``-L(f) = -logsumexp(W f + b)`` per item: ``q_new = sigmoid(w . f + c - L(f))``."""
        return -torch.logsumexp(features @ weight.T + bias, dim=1)

    @staticmethod
    def loss(u: torch.Tensor, targets: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        """``J`` without its constant, from ``u = z - L`` per item:
        ``sum weight * (softplus(u) - t_new u)``."""
        return (weights * (torch.nn.functional.softplus(u) - targets * u)).sum()

    # 5. the fit ----------------------------------------------------------------------------

    @staticmethod
    def whitening(items: torch.Tensor, weights: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``mu (h,)`` and ``A (r, h)`` such that ``A (f - mu)`` has the identity as its weighted
        covariance over the items, in the ``r`` directions they span."""
        share = weights / weights.sum()
        mu = share @ items
        centred = items - mu
        values, vectors = torch.linalg.eigh(centred.T @ (centred * share[:, None]))
        spanned = values > values.max().clamp(min=0.0) * 1e-10
        return mu, (vectors[:, spanned] / values[spanned].sqrt()).T

    def fit(self, theta0: torch.Tensor, items, offsets, targets, weights,
            alpha: float = 0.0) -> torch.Tensor:
        """``theta`` after ``epochs`` full-batch iterations of the optimizer from ``theta0`` on
        ``J(theta) + alpha / 2 ||w||^2``.

        The optimizer moves ``theta = theta0 + (A^T d, e - d . A mu)``, i.e. ``u = u_0 + d . A (f -
        mu) + e``: the same problem in whitened features, which L-BFGS and Adam solve in far fewer
        iterations than in the raw, correlated ones (a trained MLP's units are).
        """
        mu, a = self.whitening(items, weights)
        x = (items - mu) @ a.T
        u0 = items @ theta0[:-1] + theta0[-1] + offsets
        step = torch.zeros(x.shape[1] + 1, dtype=torch.float64, requires_grad=True)

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            value = self.loss(u0 + x @ step[:-1] + step[-1], targets, weights)
            if alpha > 0.0:
                value = value + 0.5 * alpha * (theta0[:-1] + a.T @ step[:-1]).square().sum()
            value.backward()
            return value

        with torch.enable_grad():  # the host grows heads under torch.no_grad()
            if self.params.optimizer == "lbfgs":
                optimizer = torch.optim.LBFGS(
                    [step], lr=1.0, max_iter=self.params.epochs, history_size=20,
                    tolerance_grad=1e-10, tolerance_change=1e-14,
                    line_search_fn="strong_wolfe")
                optimizer.step(closure)
            else:
                optimizer = torch.optim.Adam([step], lr=self.params.learning_rate)
                for _ in range(self.params.epochs):
                    optimizer.step(closure)
        step = step.detach()
        row = a.T @ step[:-1]
        return theta0 + torch.cat([row, (step[-1] - row @ mu).reshape(1)])

    # 6. the bound on the row's norm ---------------------------------------------------------

    def row_bound(self, weight: torch.Tensor) -> float | None:
        """``R``: ``max_row_norm``, or with ``"old"`` the largest norm of the old rows (None:
        no bound)."""
        bound = self.params.max_row_norm
        if bound == "old":
            return float(weight.detach().to(torch.float64).norm(dim=1).max())
        return None if bound is None else float(bound)

    def bounded_fit(self, theta0, items, offsets, targets, weights,
                    bound: float | None) -> tuple[torch.Tensor, float]:
        """``(theta, alpha)``: the minimum of ``J`` with ``||w|| <= bound``, the penalised
        minimiser for the smallest ``alpha`` (within 1% of the bound) that meets it; ``alpha`` 0
        when the unbounded minimiser does."""
        theta = self.fit(theta0, items, offsets, targets, weights)
        if bound is None or float(theta[:-1].norm()) <= bound:
            return theta, 0.0
        low, high = 0.0, 1e-4  # alpha: the bound fails at low, is to hold at high
        while True:
            theta = self.fit(theta0, items, offsets, targets, weights, alpha=high)
            if float(theta[:-1].norm()) <= bound:
                break
            if high > 1e8:
                raise RuntimeError(f"pseudo_rehearsal: no alpha up to {high:.3g} brought the "
                                   f"new row's norm to max_row_norm {bound:.3g}")
            low, high = high, 4.0 * high
        for _ in range(30):  # bisect on log alpha while the feasible row is not at the bound
            if float(theta[:-1].norm()) >= 0.99 * bound:
                break
            middle = (low * high) ** 0.5 if low > 0.0 else high / 4.0
            candidate = self.fit(theta0, items, offsets, targets, weights, alpha=middle)
            if float(candidate[:-1].norm()) <= bound:
                theta, high = candidate, middle
            else:
                low = middle
        return theta, high

    def new_unit(self, weight, bias, context):
        h = weight.shape[1]
        pseudo = _features(context, "pseudo_features", h)
        starts = _features(context, "start_features", h)
        # 0. warm start (it may draw from the generator first: one order, so one result per seed)
        row0, bias0 = self.warm_start.new_unit(weight, bias, context)
        # 1. items
        far = self.pseudo_items(pseudo, _generator(context))
        items = torch.cat([far, starts])
        # 2. targets; the weights make both sums means, the pseudo-items' times lambda
        p = self.params
        targets = torch.cat([torch.full((len(far),), p.far_share, dtype=torch.float64),
                             torch.full((len(starts),), p.prior_share, dtype=torch.float64)])
        weights = torch.cat([
            torch.full((len(far),), p.rehearsal_weight / len(far), dtype=torch.float64),
            torch.full((len(starts),), 1.0 / len(starts), dtype=torch.float64)])
        offsets = self.share_offset(weight.detach(), bias.detach(), items)
        # 5. fit
        theta0 = torch.cat([row0.reshape(-1).to(torch.float64), bias0.reshape(1)])
        bound = self.row_bound(weight)
        theta, alpha = self.bounded_fit(theta0, items, offsets, targets, weights, bound)
        self.last_fit = fit = self._report(theta0, theta, far, starts, offsets, len(far))
        fit.update(row_norm=float(theta[:-1].norm()), alpha=alpha, row_bound=bound)
        if (fit["far_share_after"] > p.far_share + 0.05
                or abs(fit["start_share_after"] - p.prior_share) > 0.1):
            scale = (f" at the scale of the old rows (the new row's norm is held at its bound "
                     f"{bound:.3g}, max_row_norm {p.max_row_norm!r}; a larger bound meets the "
                     "targets more closely with a steeper unit)") if alpha > 0 else ""
            warnings.warn(
                "pseudo_rehearsal: the head's features do not tell the candidate's start states "
                f"from the batch's other states{scale}: the new skill's mean share is "
                f"{fit['far_share_after']:.3f} at those (far_share {p.far_share}) and "
                f"{fit['start_share_after']:.3f} at the start states (prior_share "
                f"{p.prior_share}); raise rehearsal_weight to keep more of the old behaviour",
                stacklevel=2)
        return theta[:-1], theta[-1]

    @staticmethod
    def _report(theta0, theta, far, starts, offsets, k) -> dict[str, float]:
        """The new unit's mean share at the pseudo-items and at the start items, before the fit
        (the warm start) and after."""
        def share(t: torch.Tensor, items: torch.Tensor, off: torch.Tensor) -> float:
            return float(torch.sigmoid(items @ t[:-1] + t[-1] + off).mean())
        return {"pseudo_items": float(k), "start_items": float(len(starts)),
                "far_share_before": share(theta0, far, offsets[:k]),
                "far_share_after": share(theta, far, offsets[:k]),
                "start_share_before": share(theta0, starts, offsets[k:]),
                "start_share_after": share(theta, starts, offsets[k:])}

    def __repr__(self) -> str:
        values = ", ".join(f"{k}={v!r}" for k, v in self.params.model_dump().items())
        return f"PseudoRehearsalIntegrator({values})"
