"""TRPO with its update written in the order of the maths, exact Fisher products and a
whole-batch critic fit.

:class:`TRPO` is sb3-contrib's ``TRPO`` (same constructor, rollouts, saving and loading) with its
own :meth:`TRPO.train`. One update at the batch ``(s_n, a_n, A_n)``, ``n = 1..N``, policy
``pi_theta``, old parameters ``theta_0``:

1. ``g``, the gradient at ``theta_0`` of the surrogate ``L = mean_n A_n pi_theta(a_n|s_n) /
   pi_0(a_n|s_n)`` (advantages normalised to mean 0, std 1);
2. ``v -> F v + damping * v``, ``F`` the Hessian at ``theta_0`` of the mean KL between the old
   and the new policy (the Fisher information of the batch), either

   * ``fisher="autograd"``: the gradient of ``grad(KL) . v`` (a double backward through the KL,
     sb3-contrib's product), or
   * ``fisher="analytic"``: ``F`` written out, exact at ``theta_0``. For a categorical policy
     with logits ``z_n(theta)`` and probabilities ``p_n``, ``F = mean_n J_n^T (diag(p_n) - p_n
     p_n^T) J_n`` with ``J_n = dz_n / dtheta`` (several categoricals side by side, a
     MultiDiscrete action: the same block by block, their KL being the sum of theirs); for a
     diagonal Gaussian with mean ``mu_n(theta)``
     and a state-independent ``log_std`` over ``D`` action dimensions, ``F = mean_n J_n^T
     diag(sigma^-2) J_n / D`` on the network and ``2 I / D`` on ``log_std`` (no cross term;
     the ``1 / D`` because sb3-contrib's KL of a Gaussian policy is the mean of the
     per-dimension KLs, not their sum, and the trust region is that KL's). ``F v`` is one
     Jacobian-vector product ``u = J v``, a per-row weighting of ``u`` and one vector-Jacobian
     product ``J^T w``: no second derivative of the KL;

   and optionally on every ``fvp_sub_sampling``-th sample only (the products need far fewer
   samples than the gradient; the gradient and the line search keep the whole batch);
3. the search direction ``d`` from ``cg_max_steps`` conjugate-gradient iterations on ``F d = g``,
   the step ``beta = sqrt(2 target_kl / d^T F d)`` of the quadratic KL model, then a
   backtracking line search (factor ``line_search_shrinking_factor``, at most
   ``line_search_max_iter`` tries) accepting the first step whose mean KL is below
   ``target_kl`` and whose surrogate improved; the old parameters are kept when none is;
4. the critic fitted to the returns: ``critic_fit="minibatch"`` is sb3-contrib's fit
   (``n_critic_updates`` epochs of shuffled minibatches of ``batch_size``, one Adam step each);
   ``"adam"`` takes ``critic_steps`` Adam steps on the whole batch (or on minibatches of
   ``critic_batch_size``); ``"lbfgs"`` runs one L-BFGS fit of at most ``critic_steps``
   iterations on the whole batch (strong-Wolfe line search), as the original experiments fit
   their baseline once per iteration.

With ``fisher="autograd"``, ``fvp_sub_sampling=1`` and ``critic_fit="minibatch"`` the update is
sb3-contrib's, draw for draw: the same shuffles from numpy's global generator, the same
conjugate-gradient start from torch's (``tests/test_trpo.py`` compares the parameters).

The analytic products use the "double-vjp" trick: ``J^T r`` is built once as a function of a
probe ``r`` (a graph linear in ``r``), so ``J v`` is one backward through that graph, reusing the
gradient's forward pass (``torch.func.jvp`` would run a forward-mode pass per product, and was
the slower of the two at the paper's batch). Speeds of whole updates and the steps they take:
``benchmarks/bench_trpo_update.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any, Literal, get_args

import numpy as np
import torch
from gymnasium import spaces
from sb3_contrib import TRPO as ContribTRPO
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
    MultiCategoricalDistribution,
    kl_divergence,
)
from stable_baselines3.common.type_aliases import RolloutBufferSamples
from stable_baselines3.common.utils import explained_variance
from torch import nn
from torch.nn import functional as F

from asa_plugin.training.trpo_fisher import FisherProducts, _flat, _unflat

FisherMode = Literal["autograd", "analytic"]
CriticFit = Literal["minibatch", "adam", "lbfgs"]


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    max_steps: int,
    residual_tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve ``A x = b`` for a symmetric positive-definite ``A`` given as ``matvec``.

    Starts from ``1e-4 * randn`` (torch's global generator) rather than 0, as sb3-contrib does
    (a zero start divides by a vanishing residual when the gradient is tiny), and stops after
    ``max_steps`` products or once the squared residual is below ``residual_tol``.
    """
    x = 1e-4 * torch.randn_like(b)
    residual = b - matvec(x)
    residual_sq = residual @ residual
    if residual_sq < residual_tol:
        return x
    direction = residual.clone()
    for step in range(max_steps):
        a_direction = matvec(direction)
        alpha = residual_sq / (direction @ a_direction)
        x += alpha * direction
        if step == max_steps - 1:
            break
        residual -= alpha * a_direction
        new_residual_sq = residual @ residual
        if new_residual_sq < residual_tol:
            break
        direction = residual + (new_residual_sq / residual_sq) * direction
        residual_sq = new_residual_sq
    return x


class TRPO(FisherProducts, ContribTRPO):
    """sb3-contrib's TRPO with the update of this module's docstring.

    Args (besides sb3-contrib's, all keyword-only):
        fisher: ``"autograd"`` (sb3-contrib's Hessian-vector product of the KL) or
            ``"analytic"`` (the exact Fisher product; categorical and diagonal-Gaussian
            policies).
        fvp_sub_sampling: the Fisher products use every k-th sample of the batch (1: all).
        critic_fit: ``"minibatch"`` (sb3-contrib's), ``"adam"`` or ``"lbfgs"``.
        critic_steps: Adam steps (``"adam"``) or L-BFGS iterations (``"lbfgs"``) per update.
        critic_batch_size: ``"adam"`` only: minibatch size of its steps; None: the whole batch.

    sb3-contrib's own ``sub_sampling_factor`` (which thins the gradient and the line search
    as well) is not supported here: pass ``fvp_sub_sampling`` instead.
    """

    def __init__(
        self,
        policy: Any,
        env: Any,
        *args: Any,
        fisher: FisherMode = "autograd",
        fvp_sub_sampling: int = 1,
        critic_fit: CriticFit = "minibatch",
        critic_steps: int = 10,
        critic_batch_size: int | None = None,
        **kwargs: Any,
    ):
        if fisher not in get_args(FisherMode):
            raise ValueError(f"fisher={fisher!r}: use one of {list(get_args(FisherMode))}")
        if critic_fit not in get_args(CriticFit):
            raise ValueError(f"critic_fit={critic_fit!r}: use one of {list(get_args(CriticFit))}")
        for name, value in (("fvp_sub_sampling", fvp_sub_sampling),
                            ("critic_steps", critic_steps)):
            if int(value) != value or value < 1:
                raise ValueError(f"{name}={value!r}: must be an integer >= 1")
        if critic_batch_size is not None and (int(critic_batch_size) != critic_batch_size
                                              or critic_batch_size < 1):
            raise ValueError(
                f"critic_batch_size={critic_batch_size!r}: must be an integer >= 1 or None "
                "(the whole batch)"
            )
        if kwargs.get("sub_sampling_factor", 1) != 1:
            raise ValueError(
                "sub_sampling_factor: not supported by asa_plugin.training.trpo.TRPO (it would thin the "
                "gradient and the line search too); use fvp_sub_sampling, which thins only the "
                "Fisher-vector products"
            )
        self.fisher = fisher
        self.fvp_sub_sampling = int(fvp_sub_sampling)
        self.critic_fit = critic_fit
        self.critic_steps = int(critic_steps)
        self.critic_batch_size = None if critic_batch_size is None else int(critic_batch_size)
        super().__init__(policy, env, *args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if self.fisher == "analytic":
            self._check_analytic_distribution()

    def _check_analytic_distribution(self) -> None:
        dist = self.policy.action_dist
        if not isinstance(dist, (CategoricalDistribution, MultiCategoricalDistribution,
                                 DiagGaussianDistribution)):
            raise ValueError(  # noqa: TRY004 - a setting that does not fit this policy
                f"fisher='analytic' covers categorical (Discrete, MultiDiscrete) and "
                f"diagonal-Gaussian (Box) policies; this policy's distribution is "
                f"{type(dist).__name__}: use "
                "fisher='autograd'"
            )


    # ------------------------------------------------------------------ the update
    def train(self) -> None:
        """One TRPO update on the rollout buffer (steps 1-4 of the module docstring)."""
        policy = self.policy
        policy.set_training_mode(True)
        self._update_learning_rate(policy.optimizer)
        # the whole batch in one piece, shuffled as sb3-contrib draws it (numpy's generator)
        data = next(self.rollout_buffer.get(batch_size=None))
        observations, old_log_prob = data.observations, data.old_log_prob
        actions = data.actions
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        advantages = data.advantages
        if self.normalize_advantage:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        params = self._actor_parameters()

        # 1. the gradient of the surrogate at the old parameters
        latent, head = self._head(observations)
        old_dist = self._distribution(latent, head, detach=True)
        ratio = torch.exp(self._distribution(latent, head).log_prob(actions) - old_log_prob)
        surrogate = (advantages * ratio).mean()
        grads = torch.autograd.grad(surrogate, params, retain_graph=True, allow_unused=True)
        params = [p for p, grad in zip(params, grads) if grad is not None]
        gradient = _flat([grad for grad in grads if grad is not None])

        # 2. the Fisher-vector product (plus damping)
        stride = self.fvp_sub_sampling
        product = self._analytic_fvp if self.fisher == "analytic" else self._autograd_fvp
        if stride == 1:  # the gradient's forward serves the products too
            fisher = product(observations, params, forward=(latent, head))
        else:
            fisher = product(observations[::stride], params)

        def damped_fisher(vector: torch.Tensor) -> torch.Tensor:
            return fisher(vector) + self.cg_damping * vector

        # 3. conjugate gradient, the step of the quadratic KL model, backtracking line search
        direction = conjugate_gradient(damped_fisher, gradient, self.cg_max_steps)
        max_step = float(np.sqrt(2 * self.target_kl / float(direction @ damped_fisher(direction))))
        accepted, policy_objective, kl_value = self._line_search(
            params, direction, max_step, observations, actions, old_log_prob, advantages,
            old_dist, surrogate.item(),
        )

        # 4. the critic
        value_losses = self._fit_critic(params, data)

        self._n_updates += 1
        explained_var = explained_variance(self.rollout_buffer.values.flatten(),
                                           self.rollout_buffer.returns.flatten())
        self.logger.record("train/policy_objective", policy_objective)
        self.logger.record("train/value_loss", float(np.mean(value_losses)))
        self.logger.record("train/kl_divergence_loss", kl_value)
        self.logger.record("train/explained_variance", explained_var)
        self.logger.record("train/is_line_search_success", float(accepted))
        if hasattr(policy, "log_std"):
            self.logger.record("train/std", torch.exp(policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")

    @torch.no_grad()
    def _line_search(
        self,
        params: list[nn.Parameter],
        direction: torch.Tensor,
        max_step: float,
        observations: torch.Tensor,
        actions: torch.Tensor,
        old_log_prob: torch.Tensor,
        advantages: torch.Tensor,
        old_dist: Distribution,
        surrogate: float,
    ) -> tuple[bool, float, float]:
        """Try ``theta_0 + c^i beta d`` for ``i = 0, 1, ...``; keep the first step with mean KL
        below ``target_kl`` and a better surrogate, else restore ``theta_0``. Returns (accepted,
        surrogate, KL) of the kept parameters."""
        original = [p.detach().clone() for p in params]
        steps = _unflat(direction, params)
        coefficient = 1.0
        for _ in range(self.line_search_max_iter):
            for param, start, step in zip(params, original, steps):
                param.data = start + coefficient * max_step * step
            latent, head = self._head(observations)
            dist = self._distribution(latent, head)
            new_surrogate = (advantages * torch.exp(dist.log_prob(actions) - old_log_prob)).mean()
            kl = kl_divergence(dist, old_dist).mean()
            if kl < self.target_kl and new_surrogate > surrogate:
                return True, new_surrogate.item(), kl.item()
            coefficient *= self.line_search_shrinking_factor
        for param, start in zip(params, original):
            param.data = start.clone()
        return False, surrogate, 0.0

    def _fit_critic(self, actor_params: list[nn.Parameter],
                    whole: RolloutBufferSamples) -> list[float]:
        """Fit the value function to the batch's returns (``critic_fit``; ``whole``: the
        batch in one piece); the losses seen."""
        if self.critic_fit == "lbfgs":
            return self._fit_critic_lbfgs(actor_params, whole)
        policy, buffer = self.policy, self.rollout_buffer
        if self.critic_fit == "minibatch":
            batches = (data for _ in range(self.n_critic_updates)
                       for data in buffer.get(self.batch_size))
        else:
            batches = self._critic_batches(whole)
        losses = []
        for observations, returns in ((d.observations, d.returns) for d in batches):
            loss = F.mse_loss(returns, policy.predict_values(observations).flatten())
            losses.append(loss.item())
            policy.optimizer.zero_grad()
            loss.backward()
            for param in actor_params:  # the actor moves by the trust-region step only
                param.grad = None
            policy.optimizer.step()
        return losses

    def _critic_batches(self, whole: RolloutBufferSamples) -> Iterator[RolloutBufferSamples]:
        """``critic_steps`` batches for the ``adam`` fit: the whole batch each time, or
        successive minibatches of ``critic_batch_size`` from shuffled passes."""
        buffer, size = self.rollout_buffer, self.critic_batch_size
        if size is None:
            for _ in range(self.critic_steps):
                yield whole
            return
        taken = 0
        while True:
            for data in buffer.get(size):
                if taken == self.critic_steps:
                    return
                taken += 1
                yield data

    def _fit_critic_lbfgs(self, actor_params: list[nn.Parameter],
                          whole: RolloutBufferSamples) -> list[float]:
        """One L-BFGS fit (at most ``critic_steps`` iterations, strong-Wolfe line search) of
        the critic's parameters on the whole batch; a fresh optimizer each update, so its
        curvature pairs come from this batch only."""
        policy = self.policy
        actor = {id(p) for p in actor_params}
        critic_params = [p for p in policy.parameters() if id(p) not in actor]
        observations, returns = whole.observations, whole.returns
        optimizer = torch.optim.LBFGS(critic_params, lr=1.0, max_iter=self.critic_steps,
                                      line_search_fn="strong_wolfe")
        losses: list[float] = []

        def closure() -> torch.Tensor:
            optimizer.zero_grad()
            loss = F.mse_loss(returns, policy.predict_values(observations).flatten())
            loss.backward()
            losses.append(loss.item())
            return loss

        optimizer.step(closure)
        policy.optimizer.zero_grad()
        return losses
