"""One high-level TRPO update at the paper's batch: sb3-contrib's against asa_plugin.training.trpo's.

Set-up: the options adapter on Coin-gatherer as the paper ran it (5,000 high-level steps from 100
copies, horizon 50, gamma 0.99, GAE lambda 1, Discrete(17) skills, policy and critic MLP 32x32),
trained ``--warmup`` iterations with sb3-contrib's update (or loaded from ``--checkpoint``, an
``asa run`` checkpoint's ``adapter`` directory, for a state in the middle of learning), then two
rollouts of the same policy: one in the buffer the updates use, one held out.

Every repeat runs each configuration once, in turn (interleaved, so a change of the machine's
load hits all alike): a fresh model with the same weights, Adam state, buffer and generator
seeds, one timed ``train()``. Printed per configuration: the median milliseconds per update,
the ratio sb3-contrib / it, and what the update did: the accepted step's surrogate gain and KL
(``train/`` logs), the cosine between its policy step and sb3-contrib's, and the value
function's mean squared error on the held-out rollout's returns after the fit, as a share of
the error before it (below 1: the fit generalised). The ``2 threads`` lines run the same update
with two torch threads (the adapter's ``torch_threads``; one thread is its default).

``--skill-batches`` also times the update at the two shapes the ``sb3`` skill factory trains
(:mod:`asa_plugin.training.sb3`, its bundled examples): Coin-gatherer's 19,968 transitions,
Discrete(4), MLP 64x64, and Maze-bot's 2,496 transitions, Box(2) (a diagonal Gaussian), MLP
64x64; 8 critic minibatches, 10 epochs; random observations and returns with the policy's own
actions (the time of an update does not depend on the data).

Run: ``python benchmarks/bench_trpo_update.py [--repeats 7] [--warmup 20] [--checkpoint DIR]
[--skill-batches]``. :func:`measure` and :func:`measure_skill_batches` return the figures
(``benchmarks/bench_sampling.py`` prints them too).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from sb3_contrib import TRPO as ContribTRPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from asa_plugin.adapters.options import OptionsAdapter
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.training.threads import torch_threads
from asa_plugin.training.trpo import TRPO

PAPER = {"num_envs": 100, "horizon": 50, "gamma": 0.99, "gae_lambda": 1.0, "net_arch": [32, 32]}
STEPS_PER_ITERATION = 5000
REFERENCE = "sb3-contrib TRPO.train"
#: the options adapter's fields that select sb3-contrib's own update (its defaults before
#: results/trpo_check/)
SB3_UPDATE = {"fisher": "autograd", "fvp_sub_sampling": 1, "critic_fit": "minibatch"}

# name -> (class, asa_plugin.training.trpo.TRPO options, torch threads); the options are the adapter
# fields of the same names (``--set adapter.fisher=analytic ...``)
CONFIGS: dict[str, tuple[type, dict[str, Any], int]] = {
    REFERENCE: (ContribTRPO, {}, 1),
    "asa TRPO, reference settings": (TRPO, {}, 1),
    "analytic FVP": (TRPO, {"fisher": "analytic"}, 1),
    "analytic FVP 1/5": (TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5}, 1),
    "analytic FVP 1/5, adam 10 whole-batch": (
        TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5, "critic_fit": "adam",
               "critic_steps": 10}, 1),
    "analytic FVP 1/5, adam 20 x 500": (
        TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5, "critic_fit": "adam",
               "critic_steps": 20, "critic_batch_size": 500}, 1),
    "analytic FVP 1/5, lbfgs 10": (
        TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5, "critic_fit": "lbfgs",
               "critic_steps": 10}, 1),
    f"{REFERENCE}, 2 threads": (ContribTRPO, {}, 2),
    "analytic FVP 1/5, lbfgs 10, 2 threads": (
        TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5, "critic_fit": "lbfgs",
               "critic_steps": 10}, 2),
}


def prepared_adapter(warmup: int, checkpoint: Path | None, seed: int = 0):
    """The adapter after ``warmup`` iterations (or loaded), its buffer filled with one rollout,
    and a held-out rollout's ``(observations, returns)`` from the same policy."""
    adapter = OptionsAdapter(CoinGathererSuite(), seed=seed,
                             steps_per_iteration=STEPS_PER_ITERATION, **PAPER,
                             **SB3_UPDATE)  # the warm-up with sb3-contrib's update, as documented
    if checkpoint is not None:
        adapter.load(checkpoint)
    for _ in range(warmup):
        adapter.train_iteration()
    model = adapter.model
    rollouts = []
    with adapter._own_rngs():
        for _ in range(2):
            adapter.policy.set_training_mode(False)
            adapter._fill_rollout_buffer(adapter.vec_env.collect(adapter.n_steps,
                                                                 adapter._decide))
            rollouts.append(copy.deepcopy(model.rollout_buffer))
    model.rollout_buffer = rollouts[0]
    held = rollouts[1]
    observations = torch.as_tensor(held.swap_and_flatten(held.observations.copy()))
    returns = torch.as_tensor(held.swap_and_flatten(held.returns.copy())).flatten()
    return adapter, (observations, returns)


def fresh_model(source, cls: type, options: dict[str, Any]):
    """A ``cls`` model with ``source``'s settings and deep copies of its weights, Adam state
    (updated in place by Adam, so never shared) and rollout buffer."""
    model = cls("MlpPolicy", source.env, learning_rate=source.learning_rate,
                n_steps=source.n_steps, batch_size=source.batch_size, gamma=source.gamma,
                gae_lambda=source.gae_lambda, n_critic_updates=source.n_critic_updates,
                target_kl=source.target_kl, cg_max_steps=source.cg_max_steps,
                policy_kwargs=source.policy_kwargs, device="cpu", verbose=0, **options)
    model.policy.load_state_dict(copy.deepcopy(source.policy.state_dict()))
    model.policy.optimizer.load_state_dict(copy.deepcopy(source.policy.optimizer.state_dict()))
    model.rollout_buffer = copy.deepcopy(source.rollout_buffer)
    model.set_logger(copy.deepcopy(source.logger))
    return model


def _actor_vector(model) -> torch.Tensor:
    """The policy's actor parameters (names without ``value``) as one vector."""
    return torch.cat([p.detach().reshape(-1) for name, p in model.policy.named_parameters()
                      if "value" not in name])


def value_error(model, held: tuple[torch.Tensor, torch.Tensor]) -> float:
    """Mean squared error of the value function on the held-out returns."""
    observations, returns = held
    with torch.no_grad():
        values = model.policy.predict_values(observations).flatten()
    return float(((returns - values) ** 2).mean())


def measure(repeats: int = 7, warmup: int = 20, checkpoint: Path | None = None,
            configs: dict[str, tuple[type, dict[str, Any], int]] | None = None) -> dict[str, Any]:
    """Time one update per configuration, ``repeats`` times interleaved; the figures.

    Returns ``{"load": 1-min load average at the end, "value_error_before": held-out value
    error before any fit, "configs": {name: {"ms": median, "ms_all": [...], "ratio": reference
    ms / ms, "kl", "surrogate", "line_search", "value_error"}}}`` (the last four from the final
    repeat; every repeat starts from the same state and seeds, so they repeat exactly) and
    "step_cosine", the cosine between the configuration's policy step and sb3-contrib's.
    """
    configs = configs or CONFIGS
    adapter, held = prepared_adapter(warmup, checkpoint)
    source = adapter.model
    times: dict[str, list[float]] = {name: [] for name in configs}
    quality: dict[str, dict[str, float]] = {}
    steps: dict[str, torch.Tensor] = {}
    start = _actor_vector(source)
    for repeat in range(repeats + 1):  # repeat 0 warms every path up, untimed
        for name, (cls, options, threads) in configs.items():
            model = fresh_model(source, cls, options)
            torch.manual_seed(repeat)
            np.random.seed(repeat)
            with torch_threads(threads):
                started = time.perf_counter()
                model.train()
                seconds = time.perf_counter() - started
            if repeat:
                times[name].append(seconds)
            logged = model.logger.name_to_value
            quality[name] = {"kl": logged["train/kl_divergence_loss"],
                             "surrogate": logged["train/policy_objective"],
                             "line_search": logged["train/is_line_search_success"],
                             "value_error": value_error(model, held)}
            steps[name] = _actor_vector(model) - start
    reference = statistics.median(times[REFERENCE])
    figures = {}
    for name in configs:
        ms = statistics.median(times[name])
        norms = float(steps[name].norm() * steps[REFERENCE].norm())
        cosine = float(steps[name] @ steps[REFERENCE]) / norms if norms > 0 else float("nan")
        figures[name] = {"ms": 1000 * ms, "ms_all": [1000 * t for t in times[name]],
                         "ratio": reference / ms, "step_cosine": cosine, **quality[name]}
    return {"load": os.getloadavg()[0], "value_error_before": value_error(source, held),
            "configs": figures}


def report(result: dict[str, Any], repeats: int) -> str:
    header = (f"one TRPO update, Coin-gatherer, {STEPS_PER_ITERATION} transitions, "
              f"Discrete(17), MLP 32x32; median of {repeats} interleaved repeats; "
              f"load {result['load']:.2f}")
    columns = (f"{'configuration':44s} {'ms':>7s} {'ratio':>6s} {'surrogate':>10s} {'KL':>8s} "
               f"{'step cos':>8s} {'value error':>11s}")
    before = result["value_error_before"]
    note = f"held-out value error (MSE) before the fit: {before:.3g}; after it, as a share:"
    lines = [header, note, columns]
    for name, f in result["configs"].items():
        lines.append(f"{name:44s} {f['ms']:7.1f} {f['ratio']:5.2f}x {f['surrogate']:10.5f} "
                     f"{f['kl']:8.5f} {f['step_cosine']:8.4f} {f['value_error'] / before:11.3f}")
    return "\n".join(lines)


# name -> (observation size, action space, envs, steps per env) of the skill factory's examples
SKILL_BATCHES = {
    "Coin-gatherer skill": (10, gym.spaces.Discrete(4), 64, 312),
    "Maze-bot skill": (17, gym.spaces.Box(-1.0, 1.0, (2,), np.float32), 16, 156),
}
SKILL_CONFIGS: dict[str, tuple[type, dict[str, Any]]] = {
    REFERENCE: (ContribTRPO, {}),
    "analytic FVP": (TRPO, {"fisher": "analytic"}),
    "analytic FVP 1/5": (TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5}),
    "analytic FVP 1/5, lbfgs 10": (
        TRPO, {"fisher": "analytic", "fvp_sub_sampling": 5, "critic_fit": "lbfgs",
               "critic_steps": 10}),
}


class _ShapeEnv(gym.Env):
    """Only the spaces of a skill-learning env (the buffer is filled by hand)."""

    def __init__(self, obs_size: int, action_space: gym.Space):
        self.observation_space = gym.spaces.Box(-5.0, 5.0, (obs_size,), np.float32)
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        return np.zeros(self.observation_space.shape, np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, np.float32), 0.0, False, False, {}


def _skill_model(cls: type, options: dict[str, Any], shape: tuple) -> Any:
    obs_size, action_space, num_envs, n_steps = shape
    env = DummyVecEnv([lambda: _ShapeEnv(obs_size, action_space)] * num_envs)
    model = cls("MlpPolicy", env, n_steps=n_steps, batch_size=n_steps * num_envs // 8,
                learning_rate=3e-4, policy_kwargs={"net_arch": [64, 64]}, seed=0, device="cpu",
                **options)
    model.set_logger(Logger(folder=None, output_formats=[]))
    rng = np.random.default_rng(0)
    buffer = model.rollout_buffer
    starts = np.ones(num_envs, dtype=bool)
    for _ in range(n_steps):
        obs = rng.normal(size=(num_envs, obs_size)).astype(np.float32)
        with torch.no_grad():
            actions, values, log_probs = model.policy(torch.as_tensor(obs))
        buffer.add(obs, actions.numpy(), (rng.random(num_envs) < 0.05).astype(np.float32),
                   starts, values, log_probs)
        starts = rng.random(num_envs) < 0.02
    buffer.compute_returns_and_advantage(last_values=values, dones=np.zeros(num_envs))
    return model


def measure_skill_batches(repeats: int = 5) -> dict[str, dict[str, dict[str, float]]]:
    """``{shape: {configuration: {"ms": median, "ratio": reference ms / ms}}}`` of one update
    at the skill factory's batch shapes, interleaved repeats, one torch thread."""
    figures: dict[str, dict[str, dict[str, float]]] = {}
    for shape_name, shape in SKILL_BATCHES.items():
        models = {name: _skill_model(cls, options, shape)
                  for name, (cls, options) in SKILL_CONFIGS.items()}
        state = copy.deepcopy(models[REFERENCE].policy.state_dict())
        buffer = models[REFERENCE].rollout_buffer
        times: dict[str, list[float]] = {name: [] for name in models}
        for repeat in range(repeats + 1):  # repeat 0 warms up, untimed
            for name, model in models.items():
                model.policy.load_state_dict(copy.deepcopy(state))
                model.rollout_buffer = copy.deepcopy(buffer)
                torch.manual_seed(repeat)
                np.random.seed(repeat)
                with torch_threads(1):
                    started = time.perf_counter()
                    model.train()
                    seconds = time.perf_counter() - started
                if repeat:
                    times[name].append(seconds)
        reference = statistics.median(times[REFERENCE])
        figures[shape_name] = {name: {"ms": 1000 * statistics.median(t),
                                      "ratio": reference / statistics.median(t)}
                               for name, t in times.items()}
    return figures


def report_skill_batches(figures: dict[str, dict[str, dict[str, float]]], repeats: int) -> str:
    header = (f"the skill factory's TRPO update (median of {repeats} interleaved repeats; "
              f"load {os.getloadavg()[0]:.2f})")
    lines = [header]
    for shape_name, configs in figures.items():
        for name, f in configs.items():
            lines.append(f"{shape_name:20s} {name:30s} {f['ms']:8.1f} ms {f['ratio']:5.2f}x")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=20,
                        help="iterations trained before the measurement")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="an asa run's checkpoint/adapter directory to start from")
    parser.add_argument("--skill-batches", action="store_true",
                        help="also time the update at the skill factory's batch shapes")
    args = parser.parse_args()
    result = measure(args.repeats, args.warmup, args.checkpoint)
    print(report(result, args.repeats))
    if args.skill_batches:
        print(report_skill_batches(measure_skill_batches(args.repeats), args.repeats))


if __name__ == "__main__":
    main()
