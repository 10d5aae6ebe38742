"""Shared test set-up: one torch thread (tiny networks run much faster that way on 2 cores),
and a non-interactive matplotlib backend."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import textwrap

import numpy as np
import pytest
import torch

torch.set_num_threads(1)

#: the smallest spec: a three-iteration HiPPO run on Coin-gatherer
TINY_SPEC = """\
name: tiny
env: {kind: asa/CoinGatherer-v0}
adapter: {kind: hippo}
budget: {iterations: 3}
"""


@pytest.fixture
def fresh_registry():
    """An empty plugin registry before and after the test (``pytestmark =
    pytest.mark.usefixtures("fresh_registry")`` in a module that registers plugins)."""
    from asa_plugin.plugins.registry import reset_registry

    reset_registry()
    yield
    reset_registry()


def write_spec(tmp_path, text, name="spec.yaml"):
    """``text`` (dedented) written to ``tmp_path / name``; the path."""
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def unit_normalizer(d: int):
    """A ``RunningNormalizer`` of mean 1, std 1 in every one of ``d`` dimensions (fitted to a
    row of 0s and a row of 2s)."""
    from asa_plugin.training.normalization import RunningNormalizer

    return RunningNormalizer.fit(np.array([[0.0] * d, [2.0] * d]))


def untimed(metrics):
    """``metrics`` (a dict, or a list of them) without the wall-clock entries (``time_*``),
    which no seed can fix."""
    if isinstance(metrics, list):
        return [untimed(m) for m in metrics]
    return {k: v for k, v in metrics.items() if not k.startswith("time_")}


def assert_same_metrics(a, b):
    """Two lists of per-iteration metric dicts are equal up to float rounding (NaN equals NaN).
    Compared dict by dict: ``pytest.approx`` does not take a list of dicts."""
    assert len(a) == len(b)
    for i, (ma, mb) in enumerate(zip(a, b)):
        assert ma == pytest.approx(mb, nan_ok=True), f"iteration {i}"


def assert_compiled_matches_ticked(suite, extra_skills, choose, iterations):
    """Step the suite's hierarchical vec env (24 copies, horizon 6, seed 3; the skills
    ``extra_skills()`` returns added after the suite's) ``iterations`` times with the skill indices ``choose(venv, rng)``
    (``rng`` seeded 4), once compiled and once ticked; assert equal transitions and step records
    and that the compiled run ticked no primitive step. Returns the ticked run's records
    ``(skill, start_obs, end_obs, start_state, end_state, low_level_steps, reward)``."""
    from asa_plugin.sampling.vec_env import HierarchicalVecEnv

    results = []
    for compiled in (True, False):
        venv = HierarchicalVecEnv(suite.make_vector_env(24, seed=3), suite.skills(), horizon=6,
                                  skill_cap=suite.skill_cap, seed=3, compiled=compiled)
        for skill in extra_skills():
            venv.add_skill(skill)
        rng = np.random.default_rng(4)
        out = []
        for _ in range(iterations):
            obs, rewards, dones, infos = venv.step(choose(venv, rng))
            out.append((obs.copy(), rewards.copy(), dones.copy(),
                        [i["low_level_steps"] for i in infos]))
        records = [(s.skill, s.start_obs.tolist(), s.end_obs.tolist(), s.start_state.tolist(),
                    s.end_state.tolist(), s.low_level_steps, s.reward)
                   for t in venv.pop_trajectories() for s in t.steps]
        results.append((out, records, venv.sampler.runner.ticks))
    (fast, fast_records, fast_ticks), (slow, slow_records, slow_ticks) = results
    for a, b in zip(fast, slow):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert fast_records == slow_records
    assert fast_ticks == 0 < slow_ticks
    return slow_records
