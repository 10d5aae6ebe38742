"""asa_plugin.checks.adapter: the bundled suites and adapters pass; broken ones fail with a message
that names the member and what was expected."""

from __future__ import annotations

import numpy as np
import pytest
from test_options_adapter import ToySuite

from asa_plugin.adapters.option_critic import OptionCriticAdapter
from asa_plugin.adapters.options import OptionsAdapter
from asa_plugin.checks.adapter import check_adapter
from asa_plugin.checks.suite import check_suite
from asa_plugin.contracts.checking import ContractError, check_batch, check_metrics
from asa_plugin.contracts.records import Batch
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite


def options(**kw):
    return OptionsAdapter(suite=ToySuite(), seed=0, steps_per_iteration=20, num_envs=4, horizon=5,
                          net_arch=[8, 8], **kw)


def test_bundled_suites_and_adapters_pass():
    check_suite(CoinGathererSuite())
    check_suite(CoinGathererSuite(skills="shortest_path"))
    check_adapter(options)
    check_adapter(lambda: OptionCriticAdapter(suite=ToySuite(), seed=0, steps_per_iteration=20,
                                              num_envs=4, horizon=5, n_steps=5, net_arch=[8]))


def test_maze_bot_suite_passes():
    pytest.importorskip("mujoco")
    from asa_plugin.envs.maze_bot_suite import MazeBotSuite

    check_suite(MazeBotSuite())


class Broken(OptionsAdapter):
    """The options adapter with one promise broken (``breaks`` names which)."""

    breaks = ""

    def train_iteration(self):
        metrics = super().train_iteration()
        if self.breaks == "not a dict":
            return list(metrics.items())
        if self.breaks == "no n_episodes":
            metrics.pop("n_episodes")
        return metrics

    def collect_batch(self):
        batch = super().collect_batch()
        if self.breaks == "n_skills":
            return Batch(batch.trajectories, n_skills=batch.n_skills + 1)
        if self.breaks == "no states":
            for t in batch.trajectories:
                for step in t.steps:
                    step.start_state = None
        return batch

    def add_skill(self, trained, integrator, candidate):
        if self.breaks != "add_skill":
            super().add_skill(trained, integrator, candidate)



@pytest.mark.parametrize("breaks, message", [
    ("not a dict", r"train_iteration\(\) must return a dict"),
    ("no n_episodes", r"lack \['n_episodes'\]"),
    ("n_skills", r"Batch.n_skills is 7 but the agent chose from 6 skills"),
    ("no states", r"start_state and end_state are required"),
    ("add_skill", r"HRLAdapter.add_skill: n_skills must grow from 6 to 7"),
])
def test_broken_adapters_are_named(breaks, message):
    def make():
        adapter = Broken(suite=ToySuite(), seed=0, steps_per_iteration=20, num_envs=4,
                         horizon=5, net_arch=[8, 8])
        adapter.breaks = breaks
        return adapter

    with pytest.raises(ContractError, match=message):
        check_adapter(make)


def test_an_adapter_without_members_is_named():
    class Half:
        n_skills = 3

        def train_iteration(self):
            return {}

    with pytest.raises(ContractError, match=r"HRLAdapter.collect_batch: Half has no method"):
        check_adapter(Half)

    class NoSkills:
        n_skills = 0

    with pytest.raises(ContractError, match=r"HRLAdapter.n_skills: NoSkills must have n_skills"):
        check_adapter(NoSkills)


def test_metric_and_batch_checks():
    check_metrics({"avg_discounted_return": float("nan"), "avg_return": float("nan"),
                   "avg_episode_length": float("nan"), "low_level_steps": 0, "n_episodes": 0})
    with pytest.raises(ContractError, match="must be a number"):
        check_metrics({"avg_discounted_return": "x", "avg_return": 0, "avg_episode_length": 0,
                       "low_level_steps": 0, "n_episodes": 0})
    with pytest.raises(ContractError, match="must return an asa_plugin.contracts.records.Batch"):
        check_batch([], 3)


class MovingBatch:
    """A vector env whose unmasked copies move too (the sampler could not run skills)."""

    def __init__(self, inner):
        self.inner = inner
        self.num_envs = inner.num_envs
        self.observation_space, self.action_space = inner.observation_space, inner.action_space

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def step(self, actions, mask=None):
        return self.inner.step(actions, None)


def test_broken_suites_are_named():
    class NoId(CoinGathererSuite):
        env_id = None

    with pytest.raises(ContractError, match="EnvSuite.env_id"):
        check_suite(NoId())

    class Moving(CoinGathererSuite):
        def make_vector_env(self, num_envs, seed=None):
            return MovingBatch(super().make_vector_env(num_envs, seed))

    with pytest.raises(ContractError, match="copies outside the mask must not move"):
        check_suite(Moving())

    class BadSkill(CoinGathererSuite):
        def skills(self):
            skills = super().skills()
            skills[2].act = lambda obs, steps, slots: np.zeros(1, dtype=np.int64)
            return skills

    with pytest.raises(ContractError, match=r"skills\(\)\[2\].*one action per slot"):
        check_suite(BadSkill())


def test_the_runner_names_a_broken_adapter_after_its_first_iteration(tmp_path):
    from pathlib import Path

    from asa_plugin.plugins.registry import get_registry
    from asa_plugin.run.loop import Run
    from asa_plugin.spec.models import load_spec

    examples = Path(__file__).resolve().parent.parent / "examples"
    spec, _ = load_spec(examples / "coin_gatherer_base.yaml",
                        overrides={"budget": {"iterations": 2, "steps_per_iteration": 40},
                                   "adapter": {"num_envs": 4}})
    run = Run(spec, tmp_path / "r", show_progress=False)
    assert get_registry().get("adapter", "options")
    run.adapter.train_iteration = lambda: {"avg_return": 1.0}
    with pytest.raises(ContractError, match=r"lack \['avg_discounted_return'"):
        run.run()
