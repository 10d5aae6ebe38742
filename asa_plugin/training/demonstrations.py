"""Warm-starting a new skill from its own candidate (the ``replay`` warm start).

A candidate is a sequence of skills the agent already has, recorded with the env states its
occurrences started in. Replaying that sequence from those start states is therefore a free
demonstration of one way to get from each start state to (near) its end state, in as many
primitive steps as the sequence takes. The skill factory can fit its policy to these
demonstrations by maximum likelihood before reinforcement learning starts, so the sparse
end-region reward is found from the first iteration instead of by random exploration.
RL then keeps what reaches the end region and may shorten it.

The module reads in the order the factory uses it:

1. :func:`replay_candidate` executes the candidate's skills one after another in a
   :class:`~asa_plugin.contracts.protocols.VectorEnv`, from every recorded start state, with the core
   :class:`~asa_plugin.sampling.skill_runner.SkillRunner` (the same skill execution the hierarchy uses,
   ticked so that every primitive action is seen), and records the policy's observation (the
   same transformation the skill-learning env applies) and the primitive action of every
   tick: a :class:`Demonstrations`;
2. :func:`fit_policy` maximises the log-likelihood of those actions under an SB3
   actor-critic policy (Adam on the policy's own parameters; the value network is left alone).
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from asa_plugin.contracts.records import Candidate
from asa_plugin.sampling.skill_runner import SkillRunner
from asa_plugin.training.normalization import within_hypercube


@dataclass
class Demonstrations:
    """Observation/action pairs of replayed candidate executions.

    Attributes:
        observations: policy observations, shape ``(n, d_policy)`` (float32).
        actions: primitive actions taken in them, ``(n,)`` or ``(n, a)``.
        lengths: primitive steps of each replayed execution, ``(count,)``.
        reached: whether each replay ended inside its own end region (the reward's eps), ``(count,)``.
    """

    observations: np.ndarray
    actions: np.ndarray
    lengths: np.ndarray
    reached: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.reached)) if self.reached.size else 0.0


def replay_candidate(
    candidate: Candidate,
    skills: Sequence[Any],
    make_vector_env: Callable[[int, int | None], Any],
    policy_obs: Callable[[np.ndarray, np.ndarray], np.ndarray],
    normalizer: Any,
    eps: float,
    skill_cap: int,
    horizon: int,
    num_envs: int = 16,
    seed: int = 0,
) -> Demonstrations:
    """Replay ``candidate.skills`` from every start state; record (policy obs, action) pairs.

    Args:
        candidate: the detected candidate (its ``start_states`` are restored).
        skills: the agent's skill set the candidate's indices refer to; each skill is deep-copied
            first, so the agent's own skills (and their per-slot memory) are not touched.
        make_vector_env: ``make_vector_env(num_envs, seed)`` of the task.
        policy_obs: ``policy_obs(raw_obs (k, d), steps (k,))`` -> what the skill policy sees
            (normalised, clipped, with the time feature when the factory uses it).
        normalizer, eps: the end region (``max_d |phi(s)_d - phi(s_e)_d| < eps``), to report
            whether each replay reached its own end observation.
        skill_cap: primitive steps of one skill execution at most (as in the hierarchy).
        horizon: recording stops after this many primitive steps of the whole sequence (the
            skill-training horizon: longer demonstrations could not be imitated there).
        num_envs: env copies replayed at once.
        seed: seeds the env copies and the skills' generators (``skill_rng(seed, position)``).
    """
    missing = [k for k in candidate.skills if not 0 <= int(k) < len(skills)]
    if missing:
        raise ValueError(
            f"candidate {list(candidate.skills)} refers to skill {missing[0]}, but the agent has "
            f"{len(skills)} skills; pass the skill set the candidate was detected with"
        )
    if not candidate.start_states or any(s is None for s in candidate.start_states):
        raise ValueError(
            "the candidate has no restorable start states; the sequence source must record "
            "HighLevelStep.start_state to replay a candidate"
        )
    sequence = [copy.deepcopy(skills[int(k)]) for k in candidate.skills]
    obs_rows: list[np.ndarray] = []
    act_rows: list[np.ndarray] = []
    lengths: list[int] = []
    reached: list[bool] = []
    count = len(candidate.start_states)
    targets = np.asarray(candidate.end_observations, dtype=np.float64)
    batched = make_vector_env(min(num_envs, count), seed)
    try:
        n = int(batched.num_envs)
        runner = SkillRunner(batched, sequence, skill_cap, seed=seed, compiled=False)
        total = np.zeros(n, dtype=np.int64)  # primitive steps since each replay began

        def record(slots, observations, steps, actions):
            obs_rows.append(policy_obs(np.asarray(observations, dtype=np.float64),
                                       total[slots] + steps))
            act_rows.append(actions)

        for first in range(0, count, n):
            chunk = np.arange(first, min(first + n, count))
            k = chunk.size
            for i, j in enumerate(chunk):
                batched.set_state(i, candidate.start_states[int(j)])
            runner.set_observations(np.arange(n), np.asarray(batched.observations()))
            alive = np.arange(n) < k  # copies beyond the chunk stay idle
            total[:] = 0
            for position in range(len(sequence)):
                go = np.flatnonzero(alive & (total < horizon))
                if not go.size:
                    break
                runner.begin(go, np.full(go.size, position), max_steps=horizon - total[go])
                runner.run_until_stopped(record)
                slots, steps, _, terminated = runner.pop_finished()
                total[slots] += steps
                alive[slots[terminated]] = False
            lengths.extend(total[:k].tolist())
            end = np.asarray(runner.obs[:k], dtype=np.float64)
            reached.extend(within_hypercube(normalizer, end, targets[chunk], eps).tolist())
    finally:
        close = getattr(batched, "close", None)
        if callable(close):
            close()
    if not obs_rows:
        raise ValueError(f"replaying candidate {list(candidate.skills)} produced no steps")
    return Demonstrations(
        observations=np.concatenate(obs_rows).astype(np.float32),
        actions=np.concatenate(act_rows),
        lengths=np.asarray(lengths, dtype=np.int64),
        reached=np.asarray(reached, dtype=bool),
    )


def fit_policy(
    policy: Any,
    demonstrations: Demonstrations,
    epochs: int = 1000,
    learning_rate: float = 3e-3,
    batch_size: int = 256,
    seed: int = 0,
) -> list[float]:
    """Maximum-likelihood fit of an SB3 ``ActorCriticPolicy`` to the demonstrated actions.

    Optimises the policy's actor (shared layers, ``action_net``, ``log_std``) with its own Adam
    optimiser state untouched (a fresh Adam is used). Returns the mean negative log-likelihood
    of every epoch.
    """
    obs = torch.as_tensor(demonstrations.observations, dtype=torch.float32)
    actions = torch.as_tensor(np.asarray(demonstrations.actions))
    if actions.dtype == torch.float64:
        actions = actions.float()
    n = obs.shape[0]
    value_modules = [policy.value_net, getattr(policy.mlp_extractor, "value_net", torch.nn.Module())]
    value_params = {id(p) for module in value_modules for p in module.parameters()}
    params = [p for p in policy.parameters() if id(p) not in value_params]
    optimizer = torch.optim.Adam(params, lr=learning_rate)
    generator = torch.Generator().manual_seed(int(seed))
    policy.set_training_mode(True)
    losses = []
    for _ in range(int(epochs)):
        order = torch.randperm(n, generator=generator)
        total = 0.0
        for start in range(0, n, batch_size):
            idx = order[start:start + batch_size]
            distribution = policy.get_distribution(obs[idx])
            loss = -distribution.log_prob(actions[idx]).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * idx.numel()
        losses.append(total / n)
    policy.set_training_mode(False)
    return losses
