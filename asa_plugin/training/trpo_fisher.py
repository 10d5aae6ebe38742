"""Fisher-vector products of the TRPO update: analytic ones on a sub-sample (the Fisher matrix of a Gaussian or categorical head in closed form) and autograd's double backward, the reference."""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from stable_baselines3.common.distributions import (
    BernoulliDistribution,
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
    MultiCategoricalDistribution,
    StateDependentNoiseDistribution,
    kl_divergence,
)
from stable_baselines3.common.policies import BasePolicy
from torch import nn


def _flat(tensors: list[torch.Tensor]) -> torch.Tensor:
    return torch.cat([t.reshape(-1) for t in tensors])


def _unflat(vector: torch.Tensor, like: list[nn.Parameter]) -> list[torch.Tensor]:
    parts, start = [], 0
    for param in like:
        parts.append(vector[start:start + param.numel()].view_as(param))
        start += param.numel()
    return parts


class FisherProducts:
    """The Fisher-vector half of :class:`~asa_plugin.training.trpo.TRPO` (a mixin: it works on the algorithm's policy)."""

    # ------------------------------------------------------------------ the policy's outputs
    def _actor_parameters(self) -> list[nn.Parameter]:
        """The policy's parameters the actor depends on: every parameter whose name does not
        contain ``value`` (sb3-contrib's rule, right for SB3's built-in policies)."""
        return [p for name, p in self.policy.named_parameters() if "value" not in name]

    def _head(self, observations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(latent_pi, action_net(latent_pi))``: the actor's last hidden layer and the
        parameters of the action distribution (logits, or the Gaussian mean)."""
        policy = self.policy
        features = BasePolicy.extract_features(policy, observations, policy.pi_features_extractor)
        latent = policy.mlp_extractor.forward_actor(features)
        return latent, policy.action_net(latent)

    def _distribution(self, latent: torch.Tensor, head: torch.Tensor,
                      detach: bool = False) -> Distribution:
        """A fresh SB3 distribution from the head output (what ``get_distribution`` builds,
        without reusing the policy's one mutable distribution object); ``detach`` cuts it off
        the graph (the old policy)."""
        policy = self.policy
        template = policy.action_dist
        dist = copy.copy(template)
        if detach:
            latent, head = latent.detach(), head.detach()
        log_std = getattr(policy, "log_std", None)
        if log_std is not None and detach:
            log_std = log_std.detach()
        if isinstance(template, DiagGaussianDistribution):
            return dist.proba_distribution(head, log_std)
        if isinstance(template, StateDependentNoiseDistribution):
            return dist.proba_distribution(head, log_std, latent)
        if isinstance(template, (CategoricalDistribution, MultiCategoricalDistribution,
                                 BernoulliDistribution)):
            return dist.proba_distribution(action_logits=head)
        raise ValueError(f"TRPO: unsupported action distribution {type(template).__name__}")

    # ------------------------------------------------------------------ Fisher-vector products
    def _autograd_fvp(
        self, observations: torch.Tensor, params: list[nn.Parameter],
        forward: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """``v -> F v``: the gradient of ``grad(mean KL) . v`` (sb3-contrib's product);
        ``forward`` reuses ``_head(observations)`` computed with its graph."""
        latent, head = forward if forward is not None else self._head(observations)
        kl = kl_divergence(self._distribution(latent, head),
                           self._distribution(latent, head, detach=True)).mean()
        # one parameter at a time, as sb3-contrib builds it: the second backward then sums the
        # same terms in the same order (bit-identical products)
        grad_kl = _flat([torch.autograd.grad(kl, param, create_graph=True)[0] for param in params])

        def product(vector: torch.Tensor) -> torch.Tensor:
            inner = (grad_kl * vector).sum()  # sb3-contrib's summation order, bit for bit
            return _flat(list(torch.autograd.grad(inner, params, retain_graph=True)))

        return product

    def _analytic_fvp(
        self, observations: torch.Tensor, params: list[nn.Parameter],
        forward: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> Callable[[torch.Tensor], torch.Tensor]:
        """``v -> F v`` from ``J`` (the Jacobian of the head output) and the Fisher of the
        distribution in the head's coordinates; ``forward`` as for :meth:`_autograd_fvp`."""
        _, head = forward if forward is not None else self._head(observations)
        n = head.shape[0]
        gaussian = isinstance(self.policy.action_dist, DiagGaussianDistribution)
        log_std = self.policy.log_std if gaussian else None
        is_log_std = [p is log_std for p in params]
        net_params = [p for p, skip in zip(params, is_log_std) if not skip]
        # J^T r as a function of a probe r: linear in r, so d(J^T r . v)/dr = J v
        probe = torch.zeros_like(head, requires_grad=True)
        jt_probe = torch.autograd.grad(head, net_params, grad_outputs=probe, create_graph=True)
        if gaussian:  # the KL is averaged over the action dimensions as well (sb3-contrib's)
            dims = head.shape[1]
            inverse_variance = torch.exp(-2.0 * log_std.detach()) / (n * dims)
        else:  # one categorical, or several side by side (MultiDiscrete: the KL is their sum)
            dist = self.policy.action_dist
            sizes = (list(dist.action_dims) if isinstance(dist, MultiCategoricalDistribution)
                     else [head.shape[1]])
            probs = torch.cat([torch.softmax(block, dim=-1)
                               for block in torch.split(head.detach(), sizes, dim=1)], dim=1)

        def product(vector: torch.Tensor) -> torch.Tensor:
            parts = _unflat(vector, params)
            net_parts = [v for v, skip in zip(parts, is_log_std) if not skip]
            jv, = torch.autograd.grad(jt_probe, probe, grad_outputs=net_parts, retain_graph=True)
            if gaussian:
                weighted = jv * inverse_variance
            else:
                # (diag p - p p^T) per categorical block
                pjv = probs * jv
                if len(sizes) == 1:  # one categorical: its sum broadcasts, nothing to split
                    block_sums = pjv.sum(-1, keepdim=True)
                else:
                    block_sums = torch.cat([b.sum(-1, keepdim=True).expand_as(b)
                                            for b in torch.split(pjv, sizes, dim=1)], dim=1)
                weighted = (pjv - probs * block_sums) / n
            jt_weighted = iter(torch.autograd.grad(head, net_params, grad_outputs=weighted,
                                                   retain_graph=True))
            # the per-dimension KL's Hessian in log_std is 2, with no cross term to the mean
            return _flat([(2.0 / dims) * v if skip else next(jt_weighted)
                          for v, skip in zip(parts, is_log_std)])

        return product
