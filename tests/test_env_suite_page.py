"""docs/writing_an_env_suite.md is true: the package its code blocks make passes the suite
checks, behaves as the page says (seeds, restored states, the generator a checkpoint keeps,
the reference skills, optional gymnasium registration), a run of the page's spec adds a skill
and resumes, and the package installs and registers through the entry point."""

from __future__ import annotations

import importlib
import inspect
import json
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from example_packages import installed_package

from asa_plugin.plugins.registry import (
    RegistryError,
    get_plugin_manager,
    get_registry,
    reset_registry,
)

PAGE = Path(__file__).resolve().parents[1] / "docs" / "writing_an_env_suite.md"
ENV_ID = "grid/GridRoom-v0"


def page_files() -> dict[str, str]:
    """The page's code blocks that start with ``# file: NAME``, joined per file in page order."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)
    files: dict[str, list[str]] = {}
    for block in blocks:
        first, _, rest = block.partition("\n")
        match = re.fullmatch(r"# file: (\S+)", first.strip())
        if match:
            files.setdefault(match.group(1), []).append(rest)
    return {name: "\n\n".join(parts) for name, parts in files.items()}


def write_package(root: Path) -> Path:
    source = root / "asa-grid-room"
    source.mkdir()
    files = page_files()
    assert set(files) == {"pyproject.toml", "grid_room.py", "grid_room_spec.yaml"}
    for name in ("pyproject.toml", "grid_room.py"):
        (source / name).write_text(files[name])
    (root / "grid_room_spec.yaml").write_text(files["grid_room_spec.yaml"])
    return source


@pytest.fixture
def grid_room(tmp_path):
    """The page's module imported from its file and registered as a plugin (no install)."""
    source = write_package(tmp_path)
    sys.path.insert(0, str(source))
    reset_registry()
    module = importlib.import_module("grid_room")
    get_plugin_manager().register(module, name="grid_room")
    try:
        yield module
    finally:
        sys.path.remove(str(source))
        sys.modules.pop("grid_room", None)
        reset_registry()


def test_the_suite_passes_the_checks_and_its_parameters_are_validated(grid_room):
    from asa_plugin.checks.suite import check_suite

    for params in ({}, {"size": 3, "slip": 1.0, "step_length": 1}, {"size": 12, "skill_cap": 5}):
        check_suite(grid_room.GridRoomSuite(**params), num_envs=3)
    registry = get_registry()
    suite = registry.build("env", {"kind": ENV_ID, "size": 9})  # factory(**params)
    assert type(suite).__name__ == "GridRoomSuite" and suite.params.size == 9
    assert suite.skill_cap == 20 and suite.decision_reward == 0.0
    with pytest.raises(RegistryError, match=r"env\.size: Input should be greater than or equal"):
        registry.build("env", {"kind": ENV_ID, "size": 2})
    with pytest.raises(RegistryError, match=r"env\.sise: Extra inputs are not permitted"):
        registry.build("env", {"kind": ENV_ID, "sise": 9})


def test_a_seed_fixes_the_transitions_and_a_restored_state_replays_them(grid_room):
    suite = grid_room.GridRoomSuite(slip=0.5)
    a, b = suite.make_vector_env(4, seed=3), suite.make_vector_env(4, seed=3)
    actions = np.random.default_rng(0).integers(0, 4, size=(30, 4))
    masks = actions % 2 == 0
    for row in actions:
        for x, y in zip(a.step(row), b.step(row)):
            np.testing.assert_array_equal(x, y)
    b = suite.make_vector_env(4, seed=8)  # another env: its states and draws set to a's
    for i in range(4):
        b.set_state(i, a.get_state(i))
    b.rng.bit_generator.state = a.rng.bit_generator.state
    for row, mask in zip(actions, masks):
        for x, y in zip(a.step(row, mask), b.step(row, mask)):
            np.testing.assert_array_equal(x, y)
    still = grid_room.GridRoomSuite()  # without slips no draw: a state restores in any slot
    a, b = still.make_vector_env(4, seed=1), still.make_vector_env(4, seed=2)
    for i in range(4):
        np.testing.assert_array_equal(b.set_state(3 - i, a.get_state(i)), a.observations()[i])
    for row, mask in zip(actions, masks):
        for x, y in zip(a.step(row, mask), b.step(row[::-1], mask[::-1])):
            np.testing.assert_array_equal(x, y[::-1])


def _sampler(suite, env):
    from asa_plugin.sampling.sampler import HierarchySampler

    return HierarchySampler(env, suite.skills(), horizon=6, skill_cap=suite.skill_cap, seed=5)


def _collect(sampler, n=12):
    rng = np.random.default_rng(1)

    def decide(observations, copies):
        return rng.integers(0, 4, size=len(copies)), {}

    rollout = sampler.collect(n, decide)
    return rollout.observations, rollout.rewards


def test_a_sampler_checkpoint_keeps_the_generator_named_rng_and_resumes_exactly(grid_room,
                                                                                 tmp_path):
    from asa_plugin.storage.plain_state import read_state, write_state

    suite = grid_room.GridRoomSuite(slip=0.5)

    # the page's env with its generator under a name the sampler does not look for
    namespace = dict(vars(grid_room))
    source = inspect.getsource(grid_room.GridRoomVectorEnv).replace("self.rng", "self.draws")
    exec(source, namespace)  # noqa: S102
    OtherName = namespace["GridRoomVectorEnv"]
    assert not hasattr(OtherName(2), "rng")

    for make, resumes in ((grid_room.GridRoomVectorEnv, True), (OtherName, False)):
        sampler = _sampler(suite, make(8, 7, 0.5, seed=5))
        _collect(sampler)
        write_state(tmp_path / "sampler.npz", sampler.state_dict())  # plain data, no pickle
        expected = _collect(sampler)
        resumed = _sampler(suite, make(8, 7, 0.5, seed=99))
        resumed.load_state_dict(read_state(tmp_path / "sampler.npz"))
        got = _collect(resumed)
        same = all(np.array_equal(x, y) for x, y in zip(expected, got))
        assert same is resumes, resumes


def test_the_reference_skills_do_what_they_say_and_are_saved_without_pickle(grid_room, tmp_path):
    from asa_plugin.sampling.sampler import HierarchySampler
    from asa_plugin.storage.plain_state import read_state, write_state

    suite = grid_room.GridRoomSuite(size=9)
    references = suite.reference_skills()
    assert set(references) == {"ideal", "bad"}
    env = suite.make_vector_env(16, seed=0)
    sampler = HierarchySampler(env, [references["ideal"]], horizon=1, skill_cap=suite.skill_cap,
                               seed=0)
    rollout = sampler.collect(1, lambda obs, copies: (np.zeros(len(copies), dtype=int), {}))
    assert rollout.terminated.all() and (rollout.rewards == 1.0).all()  # the corner, every time
    write_state(tmp_path / "skills.npz", {"added": list(references.values())})
    restored = read_state(tmp_path / "skills.npz")["added"]
    assert [type(s).__name__ for s in restored] == ["ToCornerSkill", "RandomSkill"]
    bad = restored[1]
    bad.reset(4, np.random.default_rng(2))  # its moves are the draws of the generator it gets
    slots = np.arange(4)
    draws = np.random.default_rng(2)
    for _ in range(3):
        assert (bad.act(None, None, slots) == draws.integers(0, 4, size=4)).all()


def test_gymnasium_registration_is_optional_and_make_env_is_a_stateful_env(grid_room):
    import gymnasium as gym

    from asa_plugin.contracts.protocols import StatefulEnv

    env = grid_room.GridRoomSuite(size=5).make_env()
    assert isinstance(env, StatefulEnv) and isinstance(env, gym.Env)
    obs, _ = env.reset(seed=4)
    state = env.get_state()
    after = [env.step(1)[0] for _ in range(3)]
    np.testing.assert_array_equal(env.set_state(state), obs)
    np.testing.assert_array_equal([env.step(1)[0] for _ in range(3)], after)
    try:
        grid_room.register_with_gymnasium()
        made = gym.make(ENV_ID, size=5)
        assert made.reset(seed=4)[0].tolist() == obs.tolist()
    finally:
        gym.registry.pop(ENV_ID, None)


def test_the_pages_spec_runs_adds_a_skill_and_resumes(grid_room, tmp_path):
    from asa_plugin.run.prepare import prepare_run
    from asa_plugin.run.summary import summarize_run

    out = tmp_path / "run"
    run = prepare_run(tmp_path / "grid_room_spec.yaml", out=str(out), show_progress=False)
    assert type(run.suite).__name__ == "GridRoomSuite" and run.suite.params.slip == 0.05
    run.run()
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    [added] = [e for e in events if e["event"] == "skill_added"]
    assert (added["source"], added["iteration"], added["name"]) == ("asa", 2, "asa_1")
    assert set(added["skill_names"]) <= {"step_N", "step_E", "step_S", "step_W"}
    assert len(added["curve"]) == 2
    assert "Skill asa_1 added after iteration 2, for the sequence" in summarize_run(out)
    resumed = prepare_run(None, resume=str(out), budget=["iterations=5"], show_progress=False)
    resumed.run(resume=True)
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 5 and rows[-1].split(",")[0] == "4"
    assert resumed.adapter.n_skills == 5  # the four step skills and asa_1


@pytest.mark.slow
def test_the_package_installs_and_registers_through_the_entry_point(tmp_path, capsys):
    from asa_plugin.cli import plugins_table

    source = write_package(tmp_path)
    with installed_package(source, tmp_path / "site", "grid_room") as target:
        reg = get_registry().get("env", ENV_ID)
        assert (reg.distribution, reg.version, reg.plugin) == ("asa-grid-room", "0.1.0",
                                                              "grid_room")
        assert sys.modules["grid_room"].__file__.startswith(str(target))
        [line] = [x for x in plugins_table().splitlines() if ENV_ID in x]
        assert line.split()[:4] == ["env", ENV_ID, "asa-grid-room", "(0.1.0)"]
        # the plugin author's round trip ends green: `asa check` on the page's spec, with the
        # suite and the adapter it builds checked against their contracts
        from asa_plugin.cli import main

        assert main(["check", str(tmp_path / "grid_room_spec.yaml")]) == 0
        table = capsys.readouterr().out
        assert re.search(r"^env +grid/GridRoom-v0 .*passed$", table, flags=re.MULTILINE), table
        assert re.search(r"\b0 failed\b", table) and not re.search(r" failed$", table, re.MULTILINE), table
