"""Training a new skill with Stable-Baselines3 (the ``sb3`` skill factory, paper Sec. 4.2).

:class:`SB3SkillFactory` turns a detected :class:`~asa_plugin.contracts.records.Candidate` into a
:class:`~asa_plugin.contracts.protocols.TrainedSkill`:

1. build the skill-learning MDP over ``num_envs`` batched copies of the task
   (:class:`~asa_plugin.training.skill_env.SkillLearningVecEnv`): episodes start in the candidate's
   recorded ``start_states``, the reward says whether the paired end region was reached;
2. optionally (``warm_start: replay``) fit the policy to replays of the candidate's own skill
   sequence from those start states (:mod:`asa_plugin.training.demonstrations`);
3. train an MLP policy on it with TRPO (sb3-contrib, the paper's choice) or PPO, one policy
   update per iteration of ``steps_per_iteration`` low-level steps, reporting each iteration's
   success rate and mean episode length;
4. wrap the policy as a :class:`LearnedSkill` with the hierarchy's stop function.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy

from asa_plugin.contracts.protocols import (
    SkillTrainingContext,
    StopFunction,
    TrainedSkill,
    optional_member,
)
from asa_plugin.contracts.records import Candidate
from asa_plugin.sampling.numpy_policy import PackedLayers, numpy_actor, numpy_forward, pack_layers
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.algorithms import algorithm_class, trpo_update_options
from asa_plugin.training.demonstrations import Demonstrations, fit_policy, replay_candidate
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.sb3_params import SB3SkillFactoryParams
from asa_plugin.training.skill_env import OBS_CLIP, SkillLearningVecEnv, policy_observations
from asa_plugin.training.stop_functions import EndRegion
from asa_plugin.training.threads import torch_threads


def minibatch_size(rollout_size: int, n_minibatches: int) -> int:
    """The divisor of ``rollout_size`` closest to ``rollout_size / n_minibatches`` (>= 2 when
    possible), so SB3 never sees a truncated minibatch."""
    wanted = rollout_size / max(1, n_minibatches)
    divisors = [d for d in range(1, rollout_size + 1) if rollout_size % d == 0]
    usable = [d for d in divisors if d >= 2] or divisors
    return min(usable, key=lambda d: (abs(d - wanted), d))


# -- the trained skill -----------------------------------------------------------------------


def _ignored_schedule(_progress: float) -> float:
    """Learning-rate schedule for rebuilt policies (they are never optimised again)."""
    return 0.0


@checkpointable
class LearnedSkill:
    """A trained SB3 actor-critic policy acting as a :class:`~asa_plugin.contracts.protocols.Skill`.

    ``act`` runs one policy forward pass for all requested slots on
    ``clip(phi(obs), -10, 10)``, the observations the policy was trained on. Its saved state
    (pickling, or :mod:`asa_plugin.storage.plain_state` in checkpoints) is the policy's constructor
    arguments and weights (as numpy); loading rebuilds the policy.

    :meth:`run` executes the skill to its end in one compiled call when the env offers
    ``run_mlp_skill`` (Coin-gatherer's :class:`~asa_plugin.envs.coin_gatherer.
    CoinGathererVectorEnv`), the skill acts deterministically with a discrete action space and
    its stop function is an :class:`~asa_plugin.training.stop_functions.EndRegion`; otherwise it returns
    ``None`` and the sampler ticks the skill (``act`` plus the stop test per step).

    Args:
        policy: the trained ``ActorCriticPolicy`` (e.g. ``model.policy``).
        normalizer: phi used during training (``None`` with ``normalize_observations=False``).
        stop_function: the skill's stop function in the hierarchy.
        name: the skill's name.
        deterministic: act with the distribution's mode; otherwise sample with a generator
            seeded by :meth:`reset`.
        normalize_observations: whether the policy was trained on normalised observations.
        time_horizon: the training horizon when the policy was trained with the time feature
            (``steps / time_horizon`` is appended to its input); ``None`` without it.
        compiled_run: offer :meth:`run` (``False``: always ticked, as before it existed).
    """

    def __init__(
        self,
        policy: ActorCriticPolicy,
        normalizer: Any,
        stop_function: StopFunction,
        name: str = "asa_skill",
        deterministic: bool = True,
        normalize_observations: bool = True,
        time_horizon: int | None = None,
        compiled_run: bool = True,
    ):
        if normalize_observations and normalizer is None:
            raise ValueError(
                "LearnedSkill: you must pass the training normaliser when "
                "normalize_observations=True"
            )
        self.policy = policy.to("cpu")
        self.policy.set_training_mode(False)
        self.normalizer = normalizer
        self.stop_function = stop_function
        self.name = name
        self.deterministic = bool(deterministic)
        self.normalize_observations = bool(normalize_observations)
        if time_horizon is not None and int(time_horizon) < 1:
            raise ValueError(f"LearnedSkill: time_horizon must be >= 1 or None, not {time_horizon}")
        self.time_horizon = None if time_horizon is None else int(time_horizon)
        self._generator = torch.Generator().manual_seed(0)
        self._actor = numpy_actor(self.policy)
        self.compiled_run = bool(compiled_run)
        self._packed: PackedLayers | None = None

    # -- Skill protocol -------------------------------------------------------------------------

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        """Seed the sampling generator and reset the stop function's per-slot memory."""
        self._generator = torch.Generator().manual_seed(int(rng.integers(2**62)))
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.stop_function.begin(slots, start_observations)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """Actions for ``observations`` (k, d) of the given slots, one forward pass."""
        return self.predict(observations, steps=steps)

    def run(self, env: Any, slots: np.ndarray, max_steps: int):
        """Execute to the end in ``slots`` of ``env`` in one compiled call: ``(steps, rewards,
        terminated)``, the transitions of ticking the skill; ``None`` (the sampler ticks it)
        when ``compiled_run`` is off, ``env`` has no ``run_mlp_skill`` or
        :meth:`mlp_run_arguments` is ``None``."""
        run_mlp_skill = getattr(env, "run_mlp_skill", None)
        if not self.compiled_run or not callable(run_mlp_skill):
            return None
        arguments = self.mlp_run_arguments()
        if arguments is None:
            return None
        return run_mlp_skill(slots, max_steps, **arguments)

    def mlp_run_arguments(self) -> dict[str, Any] | None:
        """The keyword arguments of an env's ``run_mlp_skill`` that execute this skill (see
        :meth:`~asa_plugin.envs.coin_gatherer.CoinGathererVectorEnv.run_mlp_skill`), or
        ``None`` when only the ticked path computes what it does: a sampling skill, an action
        space other than ``Discrete``, a policy layout the numpy actor does not convert, a
        stop function other than :class:`~asa_plugin.training.stop_functions.EndRegion`, or a phi
        other than :class:`~asa_plugin.training.normalization.RunningNormalizer`'s.

        The policy input is formed as in :meth:`predict` (phi in float64, clipped, cast to
        float32, the time feature in float32); the actor is evaluated in float32, the numbers
        the ticked path's numpy actor multiplies, but its sums are taken in another order, so
        the logits agree to float32 rounding and an action can only differ where the two
        largest logits are that close (measured on 200,000 random inputs to four noisy 64x64
        policies: logits at most 3.3e-6 apart, 14% equal bit for bit, every action the same).
        """
        if not self.deterministic or self._actor is None:
            return None
        if not isinstance(self.policy.action_space, spaces.Discrete):
            return None
        if not isinstance(self.stop_function, EndRegion):
            return None
        test = self.stop_function.compiled_test()
        if test is None:
            return None
        if self.normalize_observations:
            normalizer = self.normalizer
            if not (isinstance(normalizer, RunningNormalizer)
                    and type(normalizer).normalize is RunningNormalizer.normalize):
                return None  # another phi: only predict() knows what it computes
            mean, scale, clip = normalizer.mean, normalizer.scale(), OBS_CLIP
        else:
            dim = int(self._actor[0][0].shape[0]) - (self.time_horizon is not None)
            mean, scale, clip = np.zeros(dim), np.ones(dim), None
        if self._packed is None:
            self._packed = pack_layers(self._actor, np.float32)
        return {"layers": self._packed, "input_mean": mean, "input_scale": scale,
                "input_clip": clip, "time_horizon": self.time_horizon, "end_region": test}

    def predict(self, observations: np.ndarray, deterministic: bool | None = None,
                steps: np.ndarray | int | None = None) -> np.ndarray:
        """Primitive actions for raw observations ``(k, d)``: ``(k,)`` ints or ``(k, a)``.

        ``steps``: primitive actions taken since each execution began; required when the skill
        was trained with the time feature (``time_horizon`` set), ignored otherwise.
        """
        if self.time_horizon is not None and steps is None:
            raise ValueError(
                f"skill {self.name!r} was trained with time_feature=True, so you must pass "
                "steps= (primitive actions taken since the skill began) to predict()"
            )
        obs = policy_observations(self.normalizer, np.asarray(observations),
                                  self.normalize_observations, steps, self.time_horizon)
        deterministic = self.deterministic if deterministic is None else deterministic
        action_space = self.policy.action_space
        if deterministic and self._actor is not None:  # fast path: the same maths in numpy
            out = numpy_forward(self._actor, np.asarray(obs, dtype=np.float32).reshape(len(obs), -1))
            if isinstance(action_space, spaces.Discrete):
                return out.argmax(axis=1).astype(np.int64)
            if isinstance(action_space, spaces.MultiDiscrete):
                bounds = np.cumsum(np.asarray(action_space.nvec).reshape(-1))[:-1]
                return np.stack([part.argmax(axis=1) for part in np.split(out, bounds, axis=1)],
                                axis=1).astype(np.int64)
            if isinstance(action_space, spaces.Box):
                return np.clip(out, action_space.low, action_space.high).astype(np.float32)
        with torch.no_grad():
            distribution = self.policy.get_distribution(torch.as_tensor(obs, dtype=torch.float32))
            if deterministic:
                actions = distribution.mode()
            else:
                actions = self._sample(distribution.distribution)
        actions = actions.cpu().numpy()
        if isinstance(action_space, spaces.Box):
            actions = np.clip(actions, action_space.low, action_space.high).astype(np.float32)
        elif isinstance(action_space, spaces.Discrete):
            actions = actions.astype(np.int64).reshape(-1)
        return actions

    def _sample(self, dist: Any) -> torch.Tensor:
        """Seeded sample from a categorical or diagonal-Gaussian action distribution."""
        if isinstance(dist, torch.distributions.Categorical):
            return torch.multinomial(dist.probs, 1, generator=self._generator).squeeze(1)
        if isinstance(dist, torch.distributions.Normal):
            noise = torch.randn(dist.mean.shape, generator=self._generator)
            return dist.mean + dist.stddev * noise
        return dist.sample()

    # -- persistence ----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """Everything except the stop function: policy class, constructor arguments, weights
        (numpy), normaliser statistics and flags. Rebuild with :meth:`from_state_dict`."""
        kwargs = dict(self.policy._get_constructor_parameters())
        kwargs.pop("lr_schedule", None)
        return {
            "name": self.name,
            "deterministic": self.deterministic,
            "normalize_observations": self.normalize_observations,
            "time_horizon": self.time_horizon,
            "compiled_run": self.compiled_run,
            "policy_class": type(self.policy),
            "policy_kwargs": kwargs,
            "policy_state": {k: v.detach().cpu().numpy().copy()
                             for k, v in self.policy.state_dict().items()},
            "normalizer": None if self.normalizer is None else self.normalizer.state_dict(),
        }

    @classmethod
    def from_state_dict(
        cls, state: dict[str, Any], stop_function: StopFunction, normalizer: Any = None
    ) -> LearnedSkill:
        """Rebuild a skill from :meth:`state_dict`; ``normalizer`` defaults to a
        ``RunningNormalizer`` loaded from the stored statistics. A state written before
        ``compiled_run`` existed loads with it off: the skill is ticked, as it ran then."""
        policy = _rebuilt_policy(state)
        if normalizer is None and state["normalizer"] is not None:
            from asa_plugin.training.normalization import RunningNormalizer

            normalizer = RunningNormalizer()
            normalizer.load_state_dict(state["normalizer"])
        return cls(policy, normalizer, stop_function, name=state["name"],
                   deterministic=state["deterministic"],
                   normalize_observations=state["normalize_observations"],
                   time_horizon=state.get("time_horizon"),
                   compiled_run=state.get("compiled_run", False))

    def __getstate__(self) -> dict[str, Any]:
        state = self.state_dict()
        state["normalizer"] = self.normalizer  # keep the object (and its type) as it is
        state["stop_function"] = self.stop_function
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        policy = _rebuilt_policy(state)
        self.__init__(policy, state["normalizer"], state["stop_function"], name=state["name"],
                      deterministic=state["deterministic"],
                      normalize_observations=state["normalize_observations"],
                      time_horizon=state.get("time_horizon"),
                      compiled_run=state.get("compiled_run", False))

    def __repr__(self) -> str:
        return f"LearnedSkill(name={self.name!r}, deterministic={self.deterministic})"


# -- the training curve ----------------------------------------------------------------------


def _rebuilt_policy(state: dict[str, Any]) -> ActorCriticPolicy:
    """The policy of a :meth:`LearnedSkill.state_dict`, rebuilt and given its weights. The
    classes it names (read from a checkpoint) must be an SB3 actor-critic policy and torch
    modules or optimizers: nothing else is called."""
    policy_class, kwargs = state["policy_class"], dict(state["policy_kwargs"])
    if not (isinstance(policy_class, type) and issubclass(policy_class, ActorCriticPolicy)):
        raise TypeError(f"a learned skill's policy_class must be an SB3 ActorCriticPolicy, not "
                        f"{policy_class!r}")
    for key, value in kwargs.items():
        if isinstance(value, type) and not issubclass(value, (torch.nn.Module,
                                                              torch.optim.Optimizer)):
            raise TypeError(f"a learned skill's policy_kwargs.{key} must be a torch module or "
                            f"optimizer class, not {value!r}")
    policy = policy_class(lr_schedule=_ignored_schedule, **kwargs)
    policy.load_state_dict({k: torch.as_tensor(v) for k, v in state["policy_state"].items()})
    return policy


class _CurveCallback(BaseCallback):
    """After each rollout: summarise the finished episodes, record and report them."""

    def __init__(self, venv: SkillLearningVecEnv,
                 progress: Callable[[int, dict[str, float]], None] | None,
                 stop_success_rate: float | None = None, patience: int = 10,
                 keep_best: bool = False, plateau: int | None = None, min_delta: float = 0.01):
        super().__init__(verbose=0)
        self.venv = venv
        self.progress = progress
        self.curve: list[dict[str, float]] = []
        self.stop_success_rate = stop_success_rate
        self.patience = patience
        self.good_iterations = 0
        self.plateau = plateau
        self.min_delta = min_delta
        self.plateau_best = -1.0
        self.since_improvement = 0
        self.stop_reason: str | None = None
        self.keep_best = keep_best
        self.best_success = -1.0
        self.best_iteration = -1
        self.best_state: dict[str, torch.Tensor] | None = None

    def _on_step(self) -> bool:
        # False ends model.learn(); it is checked from the first step of the next rollout, so
        # the update of the rollout that met the criterion still happens.
        return self.stop_reason is None

    def _on_rollout_end(self) -> None:
        iteration = len(self.curve)
        metrics = SkillLearningVecEnv.summarize(self.venv.pop_episode_stats())
        metrics["low_level_steps"] = float(self.num_timesteps)
        self.curve.append({"iteration": float(iteration), **metrics})
        if self.keep_best and metrics["episodes"] > 0 and metrics["success_rate"] >= self.best_success:
            # called before this rollout's update: the weights are those that sampled it
            self.best_success, self.best_iteration = metrics["success_rate"], iteration
            self.best_state = {k: v.detach().clone()
                               for k, v in self.model.policy.state_dict().items()}
        success = metrics.get("success_rate", 0.0)
        if self.stop_success_rate is not None:
            good = success >= self.stop_success_rate
            self.good_iterations = self.good_iterations + 1 if good else 0
            if self.good_iterations >= self.patience and self.stop_reason is None:
                self.stop_reason = (f"success rate >= {self.stop_success_rate} for "
                                    f"{self.patience} iterations")
        if self.plateau is not None:
            if success > self.plateau_best + self.min_delta:
                self.plateau_best, self.since_improvement = success, 0
            else:
                self.since_improvement += 1
            if self.since_improvement >= self.plateau and self.stop_reason is None:
                self.stop_reason = (f"success rate plateaued at {self.plateau_best:.3f} for "
                                    f"{self.plateau} iterations")
        if self.stop_reason is not None and "stopped_at_iteration" not in self.__dict__:
            self.stopped_at_iteration = iteration
        if self.progress is not None:
            self.progress(iteration, dict(metrics))


# -- the factory -----------------------------------------------------------------------------


class SB3SkillFactory:
    """The ``sb3`` skill factory: trains a new skill with TRPO or PPO (see module docstring).

    Args:
        **params: fields of :class:`SB3SkillFactoryParams`.
    """

    def __init__(self, **params: Any):
        self.params = SB3SkillFactoryParams(**params)

    @property
    def iterations(self) -> int:
        """The training budget (``skill_training.iterations``; SkillFactory's optional member)."""
        return self.params.iterations

    def build_env(self, candidate: Candidate, context: SkillTrainingContext) -> SkillLearningVecEnv:
        """The skill-learning vector env for ``candidate`` (seeded with ``context.seed``)."""
        p = self.params
        batched_env = context.make_vector_env(p.num_envs, context.seed)
        return SkillLearningVecEnv(
            batched_env,
            candidate.start_states,
            candidate.end_observations,
            reward=context.reward,
            normalizer=context.normalizer,
            horizon=p.horizon,
            seed=context.seed,
            time_feature=p.time_feature,
        )

    def build_model(self, venv: SkillLearningVecEnv, seed: int) -> Any:
        """An untrained TRPO/PPO model on ``venv`` with this factory's hyperparameters."""
        p = self.params
        n_steps = max(1, p.steps_per_iteration // venv.num_envs)
        common = {
            "learning_rate": p.learning_rate,
            "n_steps": n_steps,
            "batch_size": minibatch_size(n_steps * venv.num_envs, p.n_minibatches),
            "gamma": p.gamma,
            "policy_kwargs": {"net_arch": list(p.net_arch)},
            "seed": seed,
            "device": "cpu",
            "verbose": 0,
        }
        fast = (trpo_update_options(p.fisher, p.fvp_sub_sampling, p.critic_fit, p.critic_steps)
                if p.algorithm == "trpo" else {})
        return algorithm_class(p.algorithm, own_trpo=bool(fast))("MlpPolicy", venv, **common,
                                                                  **fast)

    def warm_start(self, model: Any, venv: SkillLearningVecEnv, candidate: Candidate,
                   context: SkillTrainingContext) -> Demonstrations:
        """Fit ``model.policy`` to replays of ``candidate.skills`` (``warm_start: replay``)."""
        p = self.params
        if context.skills is None:
            raise ValueError(
                "skill_training.warm_start is 'replay', but this adapter does not expose its "
                "skills (SkillTrainingContext.skills is None), so the candidate cannot be "
                "replayed. You must use warm_start: none with this adapter, or give the adapter "
                "a `skills` attribute listing its executable skills in high-level action order"
            )
        skill_cap = context.skill_cap if context.skill_cap is not None else p.horizon
        eps = float(optional_member(context.reward, "eps", "SkillReward"))

        def policy_obs(raw: np.ndarray, steps: np.ndarray) -> np.ndarray:
            """What the policy sees in the skill-learning env (steps since the start)."""
            return policy_observations(context.normalizer, raw, venv.normalize_observations,
                                       steps, p.horizon if p.time_feature else None)

        demonstrations = replay_candidate(
            candidate, context.skills, context.make_vector_env, policy_obs,
            context.normalizer, eps, skill_cap, p.horizon, num_envs=p.num_envs,
            seed=context.seed,
        )
        fit_policy(model.policy, demonstrations, epochs=p.warm_start_epochs,
                   learning_rate=p.warm_start_learning_rate, seed=context.seed)
        self.last_demonstrations = demonstrations
        return demonstrations

    def __call__(self, candidate: Candidate, context: SkillTrainingContext) -> TrainedSkill:
        """Train a skill from ``candidate.start_states`` to the paired end observations."""
        p = self.params
        if not candidate.start_states:
            raise ValueError(
                f"candidate {candidate.skills} has no start_states; the sequence source must "
                "record HighLevelStep.start_state (StatefulEnv.get_state()) to train skills"
            )
        venv = self.build_env(candidate, context)
        model = self.build_model(venv, context.seed)
        info: dict[str, Any] = {}
        rollout_size = model.n_steps * venv.num_envs
        curve = _CurveCallback(venv, context.progress, p.early_stop_success_rate,
                               p.early_stop_patience, p.keep_best, p.early_stop_plateau,
                               p.early_stop_min_delta)
        try:
            with torch_threads(p.torch_threads):
                if p.warm_start == "replay":
                    demonstrations = self.warm_start(model, venv, candidate, context)
                    info["replay_success_rate"] = demonstrations.success_rate
                    info["replay_median_steps"] = float(np.median(demonstrations.lengths))
                model.learn(total_timesteps=p.iterations * rollout_size, callback=curve,
                            log_interval=None)
        finally:
            venv.close()
        info["iterations"] = len(curve.curve)
        if curve.stop_reason is not None:
            info["early_stop"] = curve.stop_reason
            info["early_stop_iteration"] = curve.stopped_at_iteration
        if p.keep_best and curve.best_state is not None and curve.curve and (
            curve.curve[-1]["success_rate"] < curve.best_success
        ):
            model.policy.load_state_dict(curve.best_state)
            info["restored_iteration"] = curve.best_iteration
            info["restored_success_rate"] = curve.best_success
        skill = LearnedSkill(model.policy, context.normalizer, context.stop_function,
                             name=context.name, deterministic=p.deterministic,
                             time_horizon=p.horizon if p.time_feature else None,
                             compiled_run=p.compiled_run)
        return TrainedSkill(skill=skill, candidate=candidate, curve=curve.curve, info=info)
