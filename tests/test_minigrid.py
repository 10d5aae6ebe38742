"""MiniGrid's DoorKey suite (``asa/MiniGridDoorKey-v0``, the ``minigrid`` extra): contracts,
states, seeds, the hand-written options on a fixed layout, and a short ASA run of the example."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest

minigrid = pytest.importorskip("minigrid")

from minigrid.core.grid import Grid
from minigrid.core.world_object import Door, Goal, Key

from asa_plugin.checks.suite import check_suite
from asa_plugin.envs import minigrid_suite
from asa_plugin.envs.minigrid_suite import (
    DIR,
    DOOR_OPEN,
    MiniGridDoorKeySuite,
    MiniGridDoorKeyVectorEnv,
)
from asa_plugin.storage import plain_state

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SIZE = 8
CAP = 12


def run_option(skill, env, slot: int = 0, cap: int = CAP):
    """One execution of ``skill`` in copy ``slot``, ticked as the hierarchy sampler ticks it:
    ``(end observation, primitive steps, summed reward, terminated)``."""
    n = env.num_envs
    slots = np.array([slot])
    skill.reset(n, np.random.default_rng(0))
    obs = env.observations()
    skill.begin(slots, obs[slots])
    mask = np.zeros(n, dtype=bool)
    mask[slot] = True
    actions = np.zeros(n, dtype=np.int64)
    steps, total = 0, 0.0
    while True:
        actions[slot] = skill.act(obs[slots], np.array([steps]), slots)[0]
        obs, reward, terminated = env.step(actions, mask)
        steps += 1
        total += reward[slot]
        if terminated[slot] or steps >= cap:
            return obs[slot], steps, total, bool(terminated[slot])
        if skill.stop_function.should_stop(obs[slots], np.array([steps]), slots)[0]:
            return obs[slot], steps, total, False


def fixed_layout_state() -> dict:
    """A hand-made DoorKey-8x8: dividing wall at x=3 with the locked door at (3, 2), the key at
    (1, 4), the goal at (6, 6); the agent at (1, 1) facing east."""
    grid = Grid(SIZE, SIZE)
    grid.wall_rect(0, 0, SIZE, SIZE)
    grid.vert_wall(3, 0)
    grid.set(3, 2, Door("yellow", is_locked=True))
    grid.set(1, 4, Key("yellow"))
    grid.set(6, 6, Goal())
    return {"grid": grid.encode(), "agent": [1, 1, 0], "carrying": [], "step_count": 0}


def test_the_suite_passes_check_suite_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_suite(MiniGridDoorKeySuite(), num_envs=3)
        check_suite(MiniGridDoorKeySuite(size=5, skill_cap=8), num_envs=2)


def test_the_options_do_what_they_say_on_a_fixed_layout():
    suite = MiniGridDoorKeySuite()
    env = suite.make_vector_env(2, seed=0)
    obs = env.set_state(1, fixed_layout_state())
    assert obs.tolist() == [1, 1, 0, 0, 0, 1, 1, 4, 3, 2]  # x y dir carrying open locked key door
    unlock, forward, turn_left, turn_right = suite.skills()
    assert [s.name for s in suite.skills()] == ["unlock", "forward", "turn_left", "turn_right"]
    copy = env.envs[1]

    end, steps, reward, done = run_option(unlock, env, 1)
    # right, 2 forward, pickup (the key faced from (1, 3)); left, forward, left, forward, right,
    # toggle (the door faced from (2, 2))
    assert end.tolist() == [2, 2, 0, 1, 1, 0, 0, 0, 3, 2] and not done and reward == 0
    assert copy.carrying.type == "key" and copy.grid.get(3, 2).is_open and steps == 10
    assert env.observations()[0].tolist() != end.tolist()  # the other copy did not move

    end, steps, _, done = run_option(forward, env, 1)  # through the door to the east wall
    assert end[:3].tolist() == [6, 2, 0] and steps == 4 and not done
    end, steps, _, _ = run_option(forward, env, 1)  # blocked: one step, no move
    assert end[:3].tolist() == [6, 2, 0] and steps == 1
    end, steps, _, _ = run_option(turn_left, env, 1)
    assert end[DIR] == 3 and steps == 1
    end, _, _, _ = run_option(turn_right, env, 1)
    end, steps, _, _ = run_option(turn_right, env, 1)
    assert end[DIR] == 1 and steps == 1
    end, steps, reward, done = run_option(forward, env, 1)  # south onto the goal
    assert end[:3].tolist() == [6, 6, 1] and steps == 4 and done
    assert reward == pytest.approx(1 - 0.9 * 22 / (10 * SIZE**2))  # MiniGrid's own reward

    # unlock on an open door: one no-op step
    env.set_state(1, {**fixed_layout_state(), "agent": [2, 2, 0]})
    run_option(unlock, env, 1)
    end, steps, _, _ = run_option(unlock, env, 1)
    assert steps == 1 and end[DOOR_OPEN] == 1


def test_the_reference_skills_reach_the_goal_or_wander():
    suite = MiniGridDoorKeySuite()
    refs = suite.reference_skills()
    assert set(refs) == {"ideal", "bad"}
    env = suite.make_vector_env(1, seed=0)
    env.set_state(0, fixed_layout_state())
    _, steps, _, done = run_option(refs["ideal"], env, cap=50)
    assert steps == 1 and not done  # the door is locked: no path, it stops at once
    run_option(suite.skills()[0], env)  # unlock
    end, steps, reward, done = run_option(refs["ideal"], env, cap=50)
    # (2, 2) east: 4 forward to x=6, turn right, 4 forward = 9 steps
    assert done and reward > 0 and end[:2].tolist() == [6, 6] and steps == 9
    for seed in range(20):  # and on MiniGrid's own layouts, after unlock
        env = suite.make_vector_env(1, seed=seed)
        assert run_option(suite.skills()[0], env, cap=100)[0][DOOR_OPEN] == 1
        assert run_option(refs["ideal"], env, cap=100)[3]
    bad = refs["bad"]
    _, steps, _, _ = run_option(bad, env, cap=50)
    assert steps == minigrid_suite.BAD_STEPS


def test_a_restored_state_gives_the_same_future_in_another_env_and_slot():
    rng = np.random.default_rng(3)
    env = MiniGridDoorKeyVectorEnv(3, SIZE, seed=1)
    for _ in range(30):
        env.step(rng.integers(0, 7, size=3))
    states = env.get_states(np.arange(3))
    at_state = env.observations()[2]
    text = plain_state.dumps(states)  # checkpoints hold them without pickle
    restored = plain_state.loads(text)
    actions = rng.integers(0, 7, size=(40, 3))
    ahead = []
    for a in actions:
        obs, rew, term = env.step(a)
        ahead.append((obs[2].copy(), rew[2], term[2]))
        if term.any():
            break
    other = MiniGridDoorKeyVectorEnv(2, SIZE, seed=99)
    assert np.array_equal(other.set_state(0, restored[2]), at_state)
    for (obs, rew, term), a in zip(ahead, actions):
        got = other.step(np.array([a[2], 0]), np.array([True, False]))
        assert np.array_equal(got[0][0], obs) and got[1][0] == rew and got[2][0] == term
    with pytest.raises(ValueError, match=r"asa/MiniGridDoorKey-v0 state: .*shape \(8, 8, 3\)"):
        other.set_state(0, {"grid": np.zeros((5, 5, 3))})


def test_the_same_seed_gives_the_same_layouts_and_trajectory():
    def trajectory(seed):
        env = MiniGridDoorKeyVectorEnv(4, SIZE, seed=seed)
        rng = np.random.default_rng(0)
        out = [env.observations()]
        for _ in range(50):
            obs, rew, term = env.step(rng.integers(0, 7, size=4))
            out += [obs, rew[:, None]]
            if term.any():
                out.append(env.reset_at(np.flatnonzero(term)))
        return np.concatenate([np.asarray(x, dtype=np.float64).reshape(-1) for x in out])

    assert np.array_equal(trajectory(5), trajectory(5))
    assert not np.array_equal(trajectory(5), trajectory(6))
    env = MiniGridDoorKeyVectorEnv(2, SIZE, seed=5)
    first = env.observations()
    env.step(np.full(2, 2))
    env.seed(5)  # starts the generator anew: the same first layouts
    assert np.array_equal(env.reset_at(np.arange(2)), first)


def test_the_single_env_through_gymnasium():
    import gymnasium as gym

    import asa_plugin.envs  # noqa: F401  (registers the ids)

    env = gym.make("asa/MiniGridDoorKey-v0").unwrapped
    obs, _ = env.reset(seed=2)
    state = env.get_state()
    first = [env.step(a)[0] for a in (2, 1, 2)]
    assert np.array_equal(env.set_state(state), obs)
    assert all(np.array_equal(env.step(a)[0], o) for a, o in zip((2, 1, 2), first))


def test_a_missing_minigrid_is_one_line_naming_the_extra(monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "minigrid", None)
    with pytest.raises(ImportError, match=r"asa/MiniGridDoorKey-v0 needs the minigrid package.*"
                                          r"pip install 'asa-plugin\[minigrid\]'"):
        MiniGridDoorKeySuite()


@pytest.mark.slow  # a fresh interpreter
def test_a_wrong_field_of_the_example_is_reported_without_importing_minigrid(tmp_path):
    import yaml
    from test_cli_imports import run_asa

    raw = yaml.safe_load((EXAMPLES / "minigrid.yaml").read_text())
    raw["env"]["size"] = 3
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    result = run_asa("validate", str(path))
    assert result["status"] == 2 and "env.size: Input should be greater than or equal to 5" \
        in result["err"], result["err"]
    assert set(result["loaded"]) <= {"pydantic"}, result["loaded"]


@pytest.mark.slow  # about 15 s: torch, a few iterations and a skill training
def test_a_short_run_of_the_example_with_the_manual_rule_adds_a_skill(tmp_path):
    from asa_plugin import cli

    out = tmp_path / "run"
    assert cli.main(["run", str(EXAMPLES / "minigrid.yaml"), "--out", str(out), "--quiet",
                     "--seed", "1", "--set", "iterations=3", "adapter.num_envs=8",
                     "steps_per_iteration=128", "decision_rule.kind=manual",
                     "decision_rule.iterations=[1]", "detector.min_count=3",
                     "detector.min_f_score=1", "skill_training.iterations=1",
                     "skill_training.steps_per_iteration=128", "skill_training.num_envs=4"]) == 0
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    (added,) = [e for e in events if e["event"] == "skill_added"]
    assert added["name"] == "asa_1" and added["iteration"] == 1
    assert all(0 <= k < 4 for k in added["skills"]) and len(added["skills"]) >= 2
