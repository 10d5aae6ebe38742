"""HiPPO's update: GAE over low-level steps and PPO epochs on the joint clipped loss.

:func:`ppo_update` is one iteration's update of the adapter's networks (the manager, the skill
network, the value network and ``log_std``) from a rollout's buffer, with the adapter's
optimizer and generator (minibatch orders); :func:`fill_values` computes the value network's
values of a rollout after it was sampled (the value network is not needed to act). The loss,
the advantages and the cheaper options (``update_tanh``, ``value_inputs``) are described in
:mod:`asa_plugin.adapters.hippo`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from asa_plugin.adapters.hippo.distributions import categorical_log_prob_entropy
from asa_plugin.adapters.hippo.networks import mlp_forward

if TYPE_CHECKING:
    from asa_plugin.adapters.hippo.adapter import HippoAdapter


def clipped_surrogate(
    logp_new: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor, clip_range: float
) -> torch.Tensor:
    """PPO's per-sample ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``r = exp(new - old)``."""
    ratio = torch.exp(logp_new - logp_old)
    return torch.minimum(ratio * advantages, ratio.clamp(1 - clip_range, 1 + clip_range) * advantages)


def hippo_policy_loss(
    manager_logp_new: torch.Tensor,
    manager_logp_old: torch.Tensor,
    manager_advantages: torch.Tensor,
    skill_logp_new: torch.Tensor,
    skill_logp_old: torch.Tensor,
    skill_advantages: torch.Tensor,
    average_period: float,
    clip_range: float,
) -> dict[str, torch.Tensor]:
    """The joint clipped HiPPO policy loss (to minimise) and its two terms.

    ``manager_*`` have one entry per decision, ``skill_*`` one per low-level step executed by
    the skill network. ``manager_term = mean_k clip_h(k) / average_period``,
    ``skill_term = mean_t clip_l(t)``, ``loss = -(manager_term + skill_term)``. Empty inputs
    contribute 0.
    """
    zero = manager_logp_new.new_zeros(())
    manager_term = (
        clipped_surrogate(manager_logp_new, manager_logp_old, manager_advantages, clip_range).mean()
        / average_period
        if manager_logp_new.numel()
        else zero
    )
    skill_term = (
        clipped_surrogate(skill_logp_new, skill_logp_old, skill_advantages, clip_range).mean()
        if skill_logp_new.numel()
        else zero
    )
    return {
        "loss": -(manager_term + skill_term),
        "manager_term": manager_term,
        "skill_term": skill_term,
    }


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_end: np.ndarray,
    end_values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates over ``(T, N)`` low-level steps.

    ``episode_end[t]`` marks a terminal or truncated step, after which ``end_values[t]`` (0 on
    termination, ``V(s_T)`` on truncation) replaces the next value; ``last_values`` (N,)
    bootstraps the rollout's end.
    """
    next_values = np.concatenate([values[1:], np.asarray(last_values, values.dtype)[None]])
    next_values = np.where(episode_end, end_values, next_values)
    deltas = rewards + gamma * next_values - values
    carry = gamma * lam * ~episode_end  # float64, as the running sum below
    advantages = np.zeros_like(rewards, dtype=np.float32)
    running = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + carry[t] * running
        advantages[t] = running
    return advantages


def state_value(adapter: HippoAdapter, obs_n: torch.Tensor) -> torch.Tensor:
    """Value of a state where the manager is about to decide.

    ``V(s)``, or for the latent-dependent baseline ``sum_z pi(z|s) V(s, z, tau)`` with the
    mean period's ``tau`` for the latents (0 for added skills).
    """
    if not adapter.params.latent_dependent_baseline:
        return adapter.value_net.forward_inputs(obs_n)
    tau_mean = adapter.mean_period / adapter.period_max
    return expected_latent_value(
        adapter, obs_n, lambda z: tau_mean if z < adapter.latent_dim else 0.0
    )


def expected_latent_value(adapter: HippoAdapter, obs_n: torch.Tensor, tau_of: Any) -> torch.Tensor:
    probs = torch.softmax(adapter.manager(obs_n), dim=-1)
    k = obs_n.shape[0]
    total = torch.zeros(k)
    for z in range(adapter.n_skills):
        tau = tau_of(z)
        tau_t = tau if isinstance(tau, torch.Tensor) else torch.full((k,), float(tau))
        v = adapter.value_net(obs_n, tau_t, torch.full((k,), z, dtype=torch.long))
        total = total + probs[:, z] * v
    return total


def values(adapter: HippoAdapter, obs: np.ndarray, tau: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``V`` of ``(..., obs_dim)`` observations with their ``tau`` and ``z`` (one forward)."""
    shape = tau.shape
    v = adapter.value_net(
        torch.as_tensor(obs.reshape(-1, adapter.obs_dim)),
        torch.as_tensor(tau.reshape(-1)),
        torch.as_tensor(z.reshape(-1)),
    )
    return v.numpy().reshape(shape).astype(np.float32)


def ppo_update(adapter: HippoAdapter, buf: dict[str, np.ndarray]) -> dict[str, float]:
    """PPO epochs over the rollout (HiPPO's joint clipped loss; see the module docstring).

    What is constant over the epochs is computed once: the flat tensors, the skill
    network's (and a latent value network's) input ``[obs, tau, one_hot(z)]``, the
    advantages, the networks' layer lists; every epoch gathers all of them once in its
    permuted order and slices contiguous minibatches from that. The minibatches, their rows'
    order and the losses are those of indexing the unpermuted tensors minibatch by
    minibatch.

    With ``value_inputs: distinct`` the value network's distinct inputs are found once
    (:func:`distinct_rows`); when there are at most half a minibatch of them, every
    minibatch evaluates ``V`` on all of them and gathers its rows' values (the same loss;
    the gradients of repeated rows are summed in another order). ``adapter.value_rows`` is
    the number of rows ``V`` was evaluated on per minibatch in the last update (``None``:
    the minibatch's own rows).
    """
    p = adapter.params
    advantages = gae(
        buf["rewards"], buf["values"], buf["episode_end"], buf["end_values"],
        buf["last_values"], adapter.low_level_gamma, p.gae_lambda,
    )
    returns = advantages + buf["values"]
    flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in buf.items() if k != "last_values"}
    obs = torch.as_tensor(flat["obs"])
    tau = torch.as_tensor(flat["tau"])
    z = torch.as_tensor(flat["z"])
    decision = torch.as_tensor(flat["decision"])
    latent_step = torch.as_tensor(flat["latent_step"])
    returns_t = torch.as_tensor(returns.reshape(-1))
    skill_adv = torch.as_tensor(advantages.reshape(-1))
    manager_adv = skill_adv.clone()
    if p.latent_dependent_baseline and bool(decision.any()):
        with torch.no_grad():
            d = decision.nonzero().squeeze(-1)
            tau_d = torch.as_tensor(flat["decision_tau"])[d]
            baseline = expected_latent_value(
                adapter, obs[d], lambda zz: tau_d if zz < adapter.latent_dim else 0.0
            )
        manager_adv[d] = returns_t[d] - baseline
    if p.normalize_advantage:
        skill_adv = _standardise(skill_adv, latent_step)
        manager_adv = _standardise(manager_adv, decision)
    n_total = obs.shape[0]
    n_decisions = int(decision.sum())
    average_period = n_total / max(1, n_decisions)
    all_latent = bool(latent_step.all())
    with torch.no_grad():
        latent_inputs = adapter.skill_net.inputs(obs, tau, z)
    columns = {
        "obs": obs,
        "x": latent_inputs,
        "z": z,
        "actions": torch.as_tensor(flat["actions"]),
        "decision": decision,
        "latent_step": latent_step,
        "returns": returns_t,
        "skill_adv": skill_adv,
        "manager_adv": manager_adv,
        "old_skill_logp": torch.as_tensor(flat["skill_logp"]),
        "old_manager_logp": torch.as_tensor(flat["manager_logp"]),
    }
    value_key = "x" if getattr(adapter.value_net, "latent_inputs", False) else "obs"

    mb_size = max(1, n_total // p.minibatches)
    value_rows = None
    if p.value_inputs == "distinct":
        distinct, row_index = distinct_rows(columns[value_key])
        if 2 * len(distinct) <= mb_size:
            value_rows = distinct
            columns["value_row"] = row_index
    adapter.value_rows = None if value_rows is None else len(value_rows)
    nets = {
        "manager": adapter.manager.linears(),
        "skill": adapter.skill_net.linears(),
        "value": adapter.value_net.linears(),
    }
    parameters = adapter._parameters()
    keys = ("loss", "manager_term", "skill_term", "value_loss", "manager_entropy",
            "skill_entropy", "clip_fraction")
    logs: dict[str, list[float]] = {k: [] for k in keys}
    for _ in range(p.epochs):
        order = torch.as_tensor(adapter.rng.permutation(n_total))
        permuted = {k: v.index_select(0, order) for k, v in columns.items()}
        for start in range(0, n_total, mb_size):
            mb = {k: v[start:start + mb_size] for k, v in permuted.items()}
            terms = minibatch_loss(
                adapter, mb, average_period, all_latent, value_key, nets, value_rows
            )
            adapter.optimizer.zero_grad()
            terms["loss"].backward()
            nn.utils.clip_grad_norm_(parameters, p.max_grad_norm)
            adapter.optimizer.step()
            for k in keys:
                logs[k].append(float(terms[k].detach()))
    metrics = {k: float(np.mean(v)) for k, v in logs.items()}
    metrics["average_period"] = float(average_period)
    return metrics


def minibatch_loss(
    adapter: HippoAdapter,
    mb: dict[str, torch.Tensor],
    average_period: float,
    all_latent: bool,
    value_key: str,
    nets: dict[str, list[nn.Linear]],
    value_rows: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """The loss of one minibatch ``mb`` (rows of the update's columns) and its terms.

    ``nets`` are the layers of the manager, skill and value network (:func:`mlp_forward`
    with ``update_tanh``); ``value_rows``, when given, the distinct value inputs, with
    ``mb["value_row"]`` each row's index among them.
    """
    p = adapter.params
    tanh = p.update_tanh
    dm = mb["decision"]
    logits = mlp_forward(nets["manager"], mb["obs"][dm], tanh)
    logp_h, ent_h_rows = categorical_log_prob_entropy(logits, mb["z"][dm])
    if all_latent:
        x_l, actions_l = mb["x"], mb["actions"]
        old_l, adv_l = mb["old_skill_logp"], mb["skill_adv"]
    else:
        lm = mb["latent_step"]
        x_l, actions_l = mb["x"][lm], mb["actions"][lm]
        old_l, adv_l = mb["old_skill_logp"][lm], mb["skill_adv"][lm]
    out = mlp_forward(nets["skill"], x_l, tanh)
    logp_l, ent_l = adapter.action_dist.log_prob_entropy(out, adapter.log_std, actions_l)
    terms = hippo_policy_loss(
        logp_h, mb["old_manager_logp"][dm], mb["manager_adv"][dm],
        logp_l, old_l, adv_l,
        average_period, p.clip_range,
    )
    if value_rows is None:
        v = mlp_forward(nets["value"], mb[value_key], tanh).squeeze(-1)
    else:
        v = mlp_forward(nets["value"], value_rows, tanh).squeeze(-1)
        v = v.index_select(0, mb["value_row"])
    value_loss = 0.5 * ((mb["returns"] - v) ** 2).mean()
    ent_h = ent_h_rows.mean() if len(logp_h) else logits.new_zeros(())
    ent_l_mean = ent_l.mean() if len(logp_l) else out.new_zeros(())
    loss = (
        terms["loss"]
        - p.ent_coef_manager * ent_h
        - p.ent_coef_skill * ent_l_mean
        + p.vf_coef * value_loss
    )
    with torch.no_grad():
        clipped = ((torch.exp(logp_l - old_l) - 1).abs() > p.clip_range).float()
    return {
        "loss": loss,
        "manager_term": terms["manager_term"],
        "skill_term": terms["skill_term"],
        "value_loss": value_loss,
        "manager_entropy": ent_h,
        "skill_entropy": ent_l_mean,
        "clip_fraction": clipped.mean() if len(logp_l) else torch.zeros(()),
    }


def fill_values(adapter: HippoAdapter, buf: dict[str, np.ndarray],
                truncated_at: list[tuple[int, np.ndarray, np.ndarray]]) -> None:
    """The value network's values of a rollout: ``buf["values"]`` per step, ``end_values`` at
    truncations (``truncated_at``: tick, copies, their scaled observations) and
    ``last_values``, the bootstrap of the rollout's end, in batched forwards of the current
    weights."""
    sampling = adapter.sampling
    obs_last = adapter.scaler(sampling.obs)
    with torch.no_grad():
        buf["values"] = values(adapter, buf["obs"], buf["tau"], buf["z"])
        if truncated_at:
            ends = state_value(
                adapter, torch.as_tensor(np.concatenate([o for _, _, o in truncated_at]))
            ).numpy()
            start = 0
            for t, tr, _ in truncated_at:
                buf["end_values"][t, tr] = ends[start:start + len(tr)]
                start += len(tr)
        last = values(adapter, obs_last[None], sampling.tau()[None], sampling.z[None])[0]
        if sampling.need_decision.any():
            state_values = state_value(adapter, torch.as_tensor(obs_last)).numpy()
            last = np.where(sampling.need_decision, state_values, last)
    buf["last_values"] = last


def distinct_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The distinct rows of a 2-D tensor and each row's index among them (``rows[index] == x``).

    For float32 rows each row's 32-bit words are hashed into one 64-bit key (a fixed odd
    multiplier per column, products summed with wrap-around) and only the keys are sorted; the
    result is checked word by word (so 0.0 and -0.0 count as two rows, which costs one
    duplicate at most) and, should two different rows ever share a key, replaced by the exact
    ``np.unique(axis=0)``, as for other dtypes. On 62,500 Coin-gatherer observations (9
    columns) that took 27 ms against 181 ms for ``np.unique(axis=0)``. The rows come in the
    order of their keys, the same for the same input.
    """
    a = np.ascontiguousarray(x.detach().cpu().numpy())
    if a.ndim != 2:
        raise ValueError(f"distinct_rows takes a 2-D tensor, got shape {tuple(a.shape)}")
    if a.dtype == np.float32 and len(a):
        words = a.view(np.uint32)
        _, first, index = np.unique(_row_keys(words), return_index=True, return_inverse=True)
        index = index.reshape(-1)
        if np.array_equal(words[first][index], words):
            return torch.from_numpy(a[first]), torch.from_numpy(index.astype(np.int64))
    rows, index = np.unique(a, axis=0, return_inverse=True)
    return torch.from_numpy(rows), torch.from_numpy(index.reshape(-1).astype(np.int64))


def _row_keys(words: np.ndarray) -> np.ndarray:
    """One 64-bit key per row of 32-bit ``words``: sum of word times a fixed odd multiplier."""
    multipliers = np.random.default_rng(0).integers(
        0, 2**63, size=words.shape[1], dtype=np.uint64
    ) * np.uint64(2) + np.uint64(1)
    return (words.astype(np.uint64) * multipliers).sum(axis=1, dtype=np.uint64)


def _standardise(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Standardise ``x`` by the mean/std of its masked entries (unmasked entries unused)."""
    if int(mask.sum()) < 2:
        return x
    sel = x[mask]
    return (x - sel.mean()) / (sel.std() + 1e-8)
