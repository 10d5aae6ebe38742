"""The ``options`` adapter: a state-terminated options agent with an SB3 TRPO/PPO high level.

The high level is an SMDP policy over ``Discrete(n_skills)``: each of its actions runs one
skill until the skill's stop function fires (or the env terminates, or ``skill_cap`` primitive
steps), sampled for many env copies at once by the core
:class:`~asa_plugin.sampling.sampler.HierarchySampler` without waiting: a copy whose skill stopped is
decided again at once while the others keep running. One ASA iteration is one rollout of
``steps_per_iteration`` high-level steps (``n_steps`` consecutive steps of every copy, SB3's
rollout-buffer layout) plus one SB3 policy update, exactly as ``model.learn`` would do it:
values and log-probabilities from the policy at sampling time, ``gamma * V(terminal obs)``
added to the reward of a step truncated by the horizon, per-copy GAE bootstrapped from the
value of the last observation, then ``model.train()``.

A new skill is integrated in place: the categorical head ``policy.action_net`` gains one output
unit (:func:`asa_plugin.integration.integrators.grow_linear_head`, Adam state kept), and the policy's action
space, distribution, rollout buffer and the vector env grow with it. The algorithm object, its
value function, optimizer, logger and step counters stay the same.

A skill the run retires (``retire_unused``) keeps its unit: a forward hook on the head adds
:data:`RETIRED_LOGIT` to its logit (its probability is then exactly 0 in float32, so it is never
chosen and its row gets no gradient: the TRPO step moves it by float rounding only), the numpy sampling copy gets the same shift, and the
checkpoint records which units are masked.

The adapter keeps its own torch / numpy / ``random`` generator states and swaps them in around
everything it samples, so its results depend only on its seed and the calls made on it, not on
what other components do with the global generators meanwhile (skill training reseeds them).
"""

from __future__ import annotations

import os
import random
import time
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.distributions import CategoricalDistribution
from stable_baselines3.common.logger import Logger, make_output_format
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

from asa_plugin.adapter_kit import (
    VecEnvSkills,
    episode_metrics,
    grow_head,
    integrator_for,
    low_level_steps_of,
    make_sampler,
    pseudo_features_of,
    read_checkpoint,
    skill_cap_of,
    start_features_of,
)
from asa_plugin.adapters.options_params import OptionsAdapterParams
from asa_plugin.contracts.protocols import EnvSuite, Integrator, TrainedSkill
from asa_plugin.contracts.records import Batch, Candidate, Trajectory
from asa_plugin.sampling.numpy_policy import NumpyCategoricalPolicy
from asa_plugin.sampling.vec_env import HierarchicalVecEnv
from asa_plugin.storage.plain_state import write_state, write_weights
from asa_plugin.training.algorithms import algorithm_class, trpo_update_options
from asa_plugin.training.threads import torch_threads

POLICY_FILE = "policy.pt"  # the policy's and its optimizer's state dicts (weights only)
STATE_FILE = "state.npz"  # sampler, generators, counters (asa_plugin.storage.plain_state)
SKILLS_FILE = "skills.npz"  # the added skills (asa_plugin.storage.plain_state)
#: the files of checkpoints written before these (pickles: read by load_pickled only)
PICKLED_FILES = ("model.zip", "skills.pkl", "state.pkl")
#: the SB3 algorithm's counters a checkpoint keeps (the rest is rebuilt from the params)
MODEL_COUNTERS = ("num_timesteps", "_n_updates", "_current_progress_remaining",
                  "_total_timesteps", "_num_timesteps_at_start", "_episode_num")


#: added to a retired skill's logit: exp(-1e4) is 0 in float32, so its probability is exactly 0
#: while every logit, log-probability and entropy stays finite
RETIRED_LOGIT = -1.0e4


def _default_batch_size(buffer_size: int, limit: int = 256) -> int:
    for size in range(min(limit, buffer_size), 0, -1):
        if buffer_size % size == 0:
            return size
    return 1


class OptionsAdapter(VecEnvSkills):
    """State-terminated options agent implementing :class:`~asa_plugin.contracts.protocols.HRLAdapter`.

    Args:
        suite: the env suite (task + pre-trained skills).
        seed: seeds the env copies, the skills' generators, the network init and sampling.
        steps_per_iteration: high-level steps per training iteration (all copies together);
            SB3's ``n_steps`` is ``steps_per_iteration // num_envs``.
        **params: fields of :class:`OptionsAdapterParams`.
    """

    def __init__(
        self,
        suite: EnvSuite,
        seed: int = 0,
        steps_per_iteration: int = 5000,
        **params: Any,
    ):
        self.params = OptionsAdapterParams(**params)
        p = self.params
        if steps_per_iteration < p.num_envs:
            raise ValueError(
                f"steps_per_iteration ({steps_per_iteration}) must be at least num_envs "
                f"({p.num_envs}): every env copy takes n_steps = steps_per_iteration // num_envs "
                "high-level steps per iteration"
            )
        self.suite = suite
        self.seed = int(seed)
        self.n_steps = steps_per_iteration // p.num_envs
        self.steps_per_iteration = self.n_steps * p.num_envs
        self.skill_cap = skill_cap_of(p.skill_cap, suite)
        self.iteration = 0
        self.added_skills: list[Any] = []
        self._trajectories: list[Trajectory] = []
        self._batch_n_skills = 0
        self._numpy_policy: NumpyCategoricalPolicy | None = None
        self.retired: list[int] = []  # high-level actions masked by retire_skill
        self._mask_handle: Any = None
        self._rng_states: tuple[Any, Any, Any] | None = None

        self.vec_env = self._make_vec_env(list(suite.skills()))
        with self._own_rngs():
            torch.manual_seed(self.seed)
            np.random.seed(self.seed)
            random.seed(self.seed)
            self.model = self._make_model()
        self.model.set_logger(self._make_logger())

    # ------------------------------------------------------------------ construction
    def _make_vec_env(self, skills: list[Any]) -> HierarchicalVecEnv:
        p = self.params
        return HierarchicalVecEnv(sampler=make_sampler(
            self.suite, skills, num_envs=p.num_envs, seed=self.seed, horizon=p.horizon,
            skill_cap=self.skill_cap, gamma=p.gamma, record_states=p.record_states,
            compiled=p.compiled_skills))

    def _make_model(self) -> OnPolicyAlgorithm:
        p = self.params
        # foreach Adam: one multi-tensor step instead of a Python loop over the parameters;
        # the same arithmetic (bit-identical parameters after 6 Coin-gatherer iterations);
        # faster on a loaded machine (update 0.60 -> 0.43 s), no measurable change alone
        policy_kwargs = {"net_arch": {"pi": list(p.net_arch), "vf": list(p.net_arch)},
                         "optimizer_kwargs": {"foreach": True}}
        batch_size = p.batch_size or _default_batch_size(self.steps_per_iteration)
        common = {
            "env": self.vec_env,
            "learning_rate": p.learning_rate,
            "n_steps": self.n_steps,
            "batch_size": batch_size,
            "gamma": p.gamma,
            "gae_lambda": p.gae_lambda,
            "policy_kwargs": policy_kwargs,
            "seed": self.seed,
            "device": "cpu",
            "verbose": 0,
        }
        if p.algorithm == "trpo":
            specific = {"n_critic_updates": p.n_critic_updates, "target_kl": p.target_kl,
                        "cg_max_steps": p.cg_max_steps, **self._trpo_update_options()}
        else:
            specific = {"n_epochs": p.n_epochs, "clip_range": p.clip_range}
        return self._algorithm_class()("MlpPolicy", **specific, **common)

    def _trpo_update_options(self) -> dict[str, Any]:
        """The options of :class:`asa_plugin.training.trpo.TRPO`'s update, or ``{}`` when the params
        keep sb3-contrib's update (then sb3-contrib's class itself is used, bit for bit)."""
        p = self.params
        return trpo_update_options(p.fisher, p.fvp_sub_sampling, p.critic_fit, p.critic_steps,
                                   p.critic_batch_size)

    def _algorithm_class(self) -> type[OnPolicyAlgorithm]:
        own = self.params.algorithm == "trpo" and bool(self._trpo_update_options())
        return algorithm_class(self.params.algorithm, own_trpo=own)

    def _make_logger(self) -> Logger:
        """SB3 logger: TensorBoard output when ``tensorboard_log`` is set, else no output."""
        log_dir = self.params.tensorboard_log
        if log_dir is None:
            return Logger(folder=None, output_formats=[])
        folder = os.path.join(log_dir, "options_high_level")
        os.makedirs(folder, exist_ok=True)
        return Logger(folder=folder, output_formats=[make_output_format("tensorboard", folder)])

    @contextmanager
    def _own_rngs(self) -> Iterator[None]:
        """Run with the adapter's torch/numpy/random generator states (and torch thread
        count), then put the global ones back."""
        outer = (torch.get_rng_state(), np.random.get_state(), random.getstate())
        if self._rng_states is not None:
            torch.set_rng_state(self._rng_states[0])
            np.random.set_state(self._rng_states[1])
            random.setstate(self._rng_states[2])
        try:
            with torch_threads(self.params.torch_threads):
                yield
        finally:
            self._rng_states = (torch.get_rng_state(), np.random.get_state(), random.getstate())
            torch.set_rng_state(outer[0])
            np.random.set_state(outer[1])
            random.setstate(outer[2])

    # ------------------------------------------------------------------ HRLAdapter
    @property
    def policy(self):
        return self.model.policy

    def train_iteration(self) -> dict[str, float]:
        """One rollout of ``steps_per_iteration`` high-level steps and one update.

        Returns ``avg_discounted_return`` (per finished episode, discounted per high-level step),
        ``avg_return``, ``avg_episode_length`` (high-level steps), ``low_level_steps`` (sampled
        in this iteration), ``n_skills``, ``n_episodes`` (NaN averages when no episode ended),
        and the split ``time_sampling`` / ``time_update`` in seconds.
        """
        self.vec_env.pop_trajectories()  # anything sampled outside training is not this batch
        self.vec_env.pop_episode_stats()
        self._batch_n_skills = self.n_skills
        started = time.perf_counter()
        with self._own_rngs():
            if self.params.sampler == "lockstep":
                self.model.learn(
                    total_timesteps=self.steps_per_iteration,
                    reset_num_timesteps=False,
                    log_interval=None,
                    progress_bar=False,
                )
                sampling = float("nan")
            else:
                self.policy.set_training_mode(False)
                self._numpy_policy = (NumpyCategoricalPolicy.of(self.policy)
                                      if self.params.numpy_decide else None)
                if self._numpy_policy is not None and self.retired:
                    self._numpy_policy.actor[-1][1][self.retired] += RETIRED_LOGIT
                rollout = self.vec_env.collect(self.n_steps, self._decide)
                self._numpy_policy = None  # its weights are about to change
                sampling = rollout.seconds
                self._fill_rollout_buffer(rollout)
                self.model.train()
        seconds = time.perf_counter() - started
        self._trajectories = self.vec_env.pop_trajectories()
        stats = self.vec_env.pop_episode_stats()
        self.iteration += 1
        metrics = episode_metrics(stats, low_level_steps=low_level_steps_of(self._trajectories),
                                  n_skills=self._batch_n_skills)
        metrics["time_sampling"] = sampling
        metrics["time_update"] = float("nan") if np.isnan(sampling) else seconds - sampling
        logger = self.model.logger
        for key, value in metrics.items():
            logger.record(f"asa/{key}", value)
        logger.record("time/iteration_seconds", seconds)
        logger.record("time/high_level_steps_per_second", self.steps_per_iteration / seconds)
        logger.dump(step=self.model.num_timesteps)
        return metrics

    # ------------------------------------------------------------------ sampling without waiting
    def _decide(self, observations: np.ndarray, copies: np.ndarray) -> tuple[np.ndarray, dict]:
        """The policy's skills, values and log-probabilities for the copies at a decision point
        (what SB3's ``collect_rollouts`` computes per step, batched over the deciding copies),
        in numpy where the policy has the standard MLP layout (``numpy_decide``)."""
        if self._numpy_policy is not None:
            actions, values, log_probs = self._numpy_policy(observations)
            return actions, {"values": values, "log_probs": log_probs}
        with torch.no_grad():
            actions, values, log_probs = self.policy(torch.as_tensor(observations))
        return actions.numpy(), {"values": values.numpy().reshape(-1),
                                 "log_probs": log_probs.numpy()}

    def _fill_rollout_buffer(self, rollout: Any) -> None:
        """Put a no-wait rollout into SB3's rollout buffer as ``collect_rollouts`` would have.

        Copy ``i``'s ``n_steps`` consecutive steps are column ``i``; a step truncated by the
        horizon gets ``gamma * V(terminal observation)`` added to its reward; advantages and
        returns are SB3's own ``compute_returns_and_advantage`` (GAE per copy, bootstrapped from
        the value of each copy's last observation unless its last step ended an episode).
        """
        model, policy = self.model, self.policy
        buffer = model.rollout_buffer
        rewards = rollout.rewards.astype(np.float32)
        if rollout.truncated.any():
            t_idx, e_idx = np.nonzero(rollout.truncated)
            with torch.no_grad():
                values = policy.predict_values(
                    torch.as_tensor(rollout.terminal_observations[t_idx, e_idx])
                )
            rewards[t_idx, e_idx] += model.gamma * values.numpy().reshape(-1)
        buffer.reset()
        buffer.observations[:] = rollout.observations.reshape(buffer.observations.shape)
        buffer.actions[:] = rollout.actions.reshape(buffer.actions.shape)
        buffer.rewards[:] = rewards
        buffer.episode_starts[:] = rollout.episode_starts
        buffer.values[:] = rollout.extras["values"]
        buffer.log_probs[:] = rollout.extras["log_probs"]
        buffer.pos, buffer.full = buffer.buffer_size, True
        with torch.no_grad():
            last_values = policy.predict_values(torch.as_tensor(rollout.last_observations))
        buffer.compute_returns_and_advantage(last_values=last_values, dones=rollout.dones[-1])
        model.num_timesteps += rollout.actions.size
        model._update_current_progress_remaining(model.num_timesteps, model.num_timesteps)
        model._last_obs = rollout.last_observations
        model._last_episode_starts = self.vec_env.sampler.episode_starts.copy()

    def collect_batch(self) -> Batch:
        """The trajectories (with env states) of the iteration just trained."""
        return Batch(
            trajectories=list(self._trajectories),
            n_skills=self._batch_n_skills,
            iteration=max(self.iteration - 1, 0),
        )

    def start_features(self, observations: np.ndarray) -> torch.Tensor:
        """The policy head's input (``latent_pi``) at ``observations``, shape ``(k, h)``."""
        policy = self.policy
        with torch.no_grad():
            obs_t, _ = policy.obs_to_tensor(np.asarray(observations, dtype=np.float32))
            features = policy.extract_features(obs_t)
            if not policy.share_features_extractor:
                features = features[0]
            return policy.mlp_extractor.forward_actor(features)

    def action_probabilities(self, observations: np.ndarray) -> np.ndarray:
        """The high-level policy's skill probabilities at ``observations``, shape ``(k, n)``."""
        with torch.no_grad():
            obs_t, _ = self.policy.obs_to_tensor(np.asarray(observations, dtype=np.float32))
            dist = self.policy.get_distribution(obs_t)
            return dist.distribution.probs.cpu().numpy()

    def add_skill(
        self, trained: TrainedSkill, integrator: Integrator, candidate: Candidate | None
    ) -> None:
        """Grow the head by one unit (warm-started by ``integrator``) and use ``trained.skill``.

        With ``candidate`` None (a reference skill added without a detection) the integrator
        has nothing to imitate; unless it is a random one, the ``random`` integrator is used.
        """
        policy = self.policy
        n = self.n_skills
        seed = self.seed * 1_000_003 + n
        policy.action_net = grow_head(
            policy.action_net, integrator_for(integrator, candidate), candidate,
            start_features_of(candidate, self.start_features), seed=seed,
            optimizer=policy.optimizer,
            pseudo_features=pseudo_features_of(self.collect_batch(), candidate,
                                               self.start_features, seed),
        )
        grown = spaces.Discrete(n + 1)
        policy.action_space = grown
        policy.action_dist = CategoricalDistribution(n + 1)
        self.model.action_space = grown
        self.model.rollout_buffer.action_space = grown
        self.vec_env.add_skill(trained.skill)
        self.added_skills.append(trained.skill)
        self._mask_head()  # the new head: the retired units' mask goes with it

    def retire_skill(self, index: int) -> None:
        """Mask high-level action ``index``: the policy no longer chooses it (its probability
        is 0); the unit, its weights and the skill stay, so a checkpoint keeps its shape."""
        if not 0 <= int(index) < self.n_skills:
            raise ValueError(f"retire_skill: index {index} is not a skill of this adapter "
                             f"(0..{self.n_skills - 1})")
        if int(index) not in self.retired:
            self.retired.append(int(index))
        self._mask_head()

    def _mask_head(self) -> None:
        """(Re)attach the hook that adds RETIRED_LOGIT to the retired units' logits."""
        if self._mask_handle is not None:
            self._mask_handle.remove()
            self._mask_handle = None
        if not self.retired:
            return
        mask = torch.zeros(self.n_skills)
        mask[self.retired] = RETIRED_LOGIT

        def masked(module: Any, inputs: Any, output: torch.Tensor) -> torch.Tensor:
            return output + mask.to(output.dtype)

        self._mask_handle = self.policy.action_net.register_forward_hook(masked)

    # ------------------------------------------------------------------ checkpoints
    def save(self, directory: Path) -> None:
        """Write the policy's and its optimizer's state dicts (``policy.pt``), the added skills
        (``skills.npz``) and the sampler, generator and SB3 counter state (``state.npz``): no
        pickle, so loading them cannot run code. Each file is written to a temporary name,
        then renamed into place. An added skill that cannot be saved without pickle raises
        :class:`~asa_plugin.storage.plain_data.NotPlainData` naming it."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        model = self.model
        counters = {name: getattr(model, name) for name in MODEL_COUNTERS}
        state = {
            "format": 2,
            "n_base_skills": self.n_skills - len(self.added_skills),
            "n_skills": self.n_skills,
            "iteration": self.iteration,
            "batch_n_skills": self._batch_n_skills,
            "retired": list(self.retired),
            "vec_env": self.vec_env.state_dict(),
            "last_episode_starts": self.vec_env.sampler.episode_starts.copy(),
            "rng_states": self._rng_states,
            "model": counters,
            "ep_info_buffer": None if model.ep_info_buffer is None else list(model.ep_info_buffer),
            "ep_success_buffer": (None if model.ep_success_buffer is None
                                  else list(model.ep_success_buffer)),
        }
        write_state(directory / SKILLS_FILE, self.added_skills,
                    f"{type(self).__name__}.save: added_skills")
        write_state(directory / STATE_FILE, state, f"{type(self).__name__}.save: state")
        write_weights(directory / POLICY_FILE, {"policy": self.policy.state_dict(),
                                                "optimizer": self.policy.optimizer.state_dict()})

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote; sampling and training then continue identically.

        The SB3 algorithm is built anew from the adapter's params (for the saved number of
        skills), then given the saved weights, optimizer state and counters."""
        directory = Path(directory)
        (state, added), weights = read_checkpoint(
            directory, "OptionsAdapter", (STATE_FILE, SKILLS_FILE), POLICY_FILE,
            ("policy", "optimizer"), pickled=PICKLED_FILES, label="options")
        if not isinstance(added, list):
            raise ValueError(  # noqa: TRY004 (a damaged file, not an argument of a wrong type)
                f"{directory / SKILLS_FILE}: not the added skills written by OptionsAdapter.save()")
        base = self._check_base_skills(directory, state)
        if state["n_skills"] != len(base) + len(added):
            raise ValueError(f"{directory / SKILLS_FILE}: {len(added)} added skills, but "
                             f"{directory / STATE_FILE} counts {state['n_skills']} skills")
        self.vec_env = self._make_vec_env(base + list(added))
        self.vec_env.load_state_dict(state["vec_env"])
        with self._own_rngs():  # building seeds the global generators: the adapter's own
            self.model = self._make_model()
        policy = self.model.policy
        policy.load_state_dict(weights["policy"])
        policy.optimizer.load_state_dict(weights["optimizer"])
        for name, value in state["model"].items():
            if name in MODEL_COUNTERS:
                setattr(self.model, name, value)
        for name in ("ep_info_buffer", "ep_success_buffer"):
            if state[name] is not None:
                setattr(self.model, name, deque(state[name], maxlen=self.model._stats_window_size))
        self._restore(state, added)

    def _check_base_skills(self, directory: Path, state: dict[str, Any]) -> list[Any]:
        base = list(self.suite.skills())
        if state["n_base_skills"] != len(base):
            raise ValueError(
                f"{directory / STATE_FILE}: saved with {state['n_base_skills']} suite skills but "
                f"the suite now has {len(base)}; load with the same env suite"
            )
        return base

    def _restore(self, state: dict[str, Any], added: list[Any]) -> None:
        """What :meth:`load` and :meth:`load_pickled` restore alike, after the model."""
        self.model.set_logger(self._make_logger())
        self.model._last_obs = self.vec_env.current_observations
        self.model._last_episode_starts = np.array(state["last_episode_starts"], dtype=bool)
        if "episode_starts" not in state["vec_env"]:  # checkpoints written before the sampler kept them
            self.vec_env.sampler.episode_starts[:] = self.model._last_episode_starts
        self.added_skills = list(added)
        self.iteration = state["iteration"]
        self._batch_n_skills = state["batch_n_skills"]
        self._rng_states = state["rng_states"]
        self._trajectories = []
        self.retired = [int(i) for i in state.get("retired", [])]  # older checkpoints: none
        self._mask_handle = None  # the model was built anew: no hook on its head yet
        self._mask_head()

    def load_pickled(self, directory: Path) -> None:
        """Restore a checkpoint of an earlier version (``model.zip``, ``skills.pkl``,
        ``state.pkl``): this unpickles them, which runs any code they hold. Only
        ``asa convert-checkpoint --trust`` calls it, to write them again with :meth:`save`."""
        import pickle

        directory = Path(directory)

        def unpickle(path: Path) -> Any:
            with open(path, "rb") as f:
                return pickle.load(f)  # the user trusts this folder (--trust)

        state = unpickle(directory / "state.pkl")
        added = unpickle(directory / "skills.pkl")
        base = self._check_base_skills(directory, state)
        self.vec_env = self._make_vec_env(base + list(added))
        self.vec_env.load_state_dict(state["vec_env"])
        with self._own_rngs():
            self.model = self._algorithm_class().load(directory / "model.zip", env=self.vec_env,
                                                      device="cpu")
        if self.params.algorithm == "trpo":  # the params choose the update, not the zip
            for name, value in self._trpo_update_options().items():
                setattr(self.model, name, value)
        self._restore(state, added)
