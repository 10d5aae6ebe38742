"""Coin-gatherer env: map parsing, dynamics, exact state restore, batch == single, rendering."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import asa_plugin.envs  # noqa: F401  (registers the gymnasium ids)
from asa_plugin.contracts.protocols import StatefulEnv, VectorEnv
from asa_plugin.contracts.records import Trajectory
from asa_plugin.envs.coin_gatherer import (
    N_COINS,
    STATE_SIZE,
    CoinGathererEnv,
    CoinGathererVectorEnv,
    load_map,
    parse_map,
    plot_heatmap,
    visitation_counts,
)

N, E, S, W = 0, 1, 2, 3


def _state(row, col, holding=0, picked=(0,) * N_COINS):
    picked = list(picked)
    return np.array([row, col, holding, *picked, sum(picked) - holding], dtype=np.int64)


def _random_state(rng: np.random.Generator) -> np.ndarray:
    """A random consistent state, often close to a coin or the drop-off."""
    game_map = load_map()
    kind = rng.integers(3)
    picked = rng.integers(2, size=N_COINS)
    if kind == 0:  # next to the drop-off with a coin in hand
        picked[:] = 1
        picked[rng.integers(N_COINS)] = rng.integers(2)
        holding = 1
        cell = game_map.cell(rng.integers(38, 42), rng.integers(43, 66))
    elif kind == 1:  # near a coin, empty-handed
        picked[:] = 1
        holding = 0
        k = rng.integers(N_COINS)
        picked[k] = 0
        row, col = game_map.position(game_map.coin_cells[k])
        cell = game_map.cell(row + rng.integers(-2, 3), col + rng.integers(-2, 3))
    else:
        free = game_map.free_cells()
        cell = free[rng.integers(len(free))]
        holding = int(picked.any() and rng.integers(2))
    row, col = game_map.position(cell)
    return _state(row, col, holding, picked)


# -- map ----------------------------------------------------------------------------------------


def test_map_layout():
    game_map = load_map()
    assert (game_map.rows, game_map.cols) == (46, 68)
    assert len(game_map.coin_cells) == N_COINS
    assert [game_map.position(c) for c in game_map.coin_cells] == [
        (6, 5), (6, 18), (6, 33), (37, 5), (37, 18), (37, 33)
    ]
    assert game_map.dropoff.reshape(46, 68)[42:45, 42:67].all()
    # walls block: from (1, 1) north and west stay, east and south move
    cell = game_map.cell(1, 1)
    assert game_map.next_cell[cell].tolist() == [
        cell, game_map.cell(1, 2), game_map.cell(2, 1), cell
    ]


def _map_text() -> str:
    return "\n".join("".join(row) for row in load_map().chars)


def test_parse_map_errors_name_file_and_line():
    lines = _map_text().splitlines()
    bad = lines.copy()
    bad[5] = bad[5][:10] + "x" + bad[5][11:]
    with pytest.raises(ValueError, match=r"m\.txt:6: unknown map character 'x' at column 10"):
        parse_map("\n".join(bad), source="m.txt")
    short = lines.copy()
    short[3] = short[3][:-1]
    with pytest.raises(ValueError, match=r"m\.txt:4: .*68 characters"):
        parse_map("\n".join(short), source="m.txt")
    with pytest.raises(ValueError, match="46 rows"):
        parse_map("\n".join(lines[:-1]), source="m.txt")
    no_coin = _map_text().replace("C", ".", 1)
    with pytest.raises(ValueError, match="exactly 6 coins"):
        parse_map(no_coin, source="m.txt")
    open_border = lines.copy()
    open_border[10] = "." + open_border[10][1:]
    with pytest.raises(ValueError, match=r"m\.txt:11: the map border"):
        parse_map("\n".join(open_border), source="m.txt")


# -- single env -------------------------------------------------------------------------------


def test_check_env_and_protocol():
    env = CoinGathererEnv()
    check_env(env, skip_render_check=True)
    assert isinstance(env, StatefulEnv)
    made = gym.make("asa/CoinGatherer-v0", render_mode="rgb_array")
    check_env(made.unwrapped)
    made.close()


def test_reset_starts_on_start_tiles_and_is_seeded():
    env = CoinGathererEnv()
    game_map = env.map
    starts = {game_map.position(c) for c in game_map.start_cells}
    seen = set()
    for seed in range(40):
        obs, _ = env.reset(seed=seed)
        assert (int(obs[0]), int(obs[1])) in starts
        assert obs[2:].sum() == 0
        seen.add((int(obs[0]), int(obs[1])))
        obs2, _ = CoinGathererEnv().reset(seed=seed)
        np.testing.assert_array_equal(obs, obs2)
    assert len(seen) > 20  # uniform over 289 tiles: 40 draws hit many different ones


def test_walls_block_and_pickup_and_delivery():
    env = CoinGathererEnv()
    env.reset(seed=0)
    obs = env.set_state(_state(1, 1))
    obs, r, term, trunc, _ = env.step(N)
    assert obs[:2].tolist() == [1, 1] and r == 0 and not term and not trunc
    # walk onto coin 0 at (6, 5) from (5, 5)
    env.set_state(_state(5, 5))
    obs, *_ = env.step(S)
    assert obs.tolist() == [6, 5, 1, 1, 0, 0, 0, 0, 0]
    # holding coin 0, walking over coin 1 does not pick it
    env.set_state(_state(5, 18, holding=1, picked=(1, 0, 0, 0, 0, 0)))
    obs, *_ = env.step(S)
    assert obs[2:].tolist() == [1, 1, 0, 0, 0, 0, 0]
    # delivering the last coin: reward 1 and termination
    env.set_state(_state(41, 50, holding=1, picked=(1,) * 6))
    obs, r, term, *_ = env.step(S)
    assert obs[:3].tolist() == [42, 50, 0] and r == 1.0 and term
    assert env.get_state()[-1] == N_COINS
    # a delivered coin stays picked and is not picked again
    env.set_state(_state(5, 5, picked=(1, 0, 0, 0, 0, 0)))
    obs, *_ = env.step(S)
    assert obs[2] == 0


def test_set_state_restores_the_exact_future():
    rng = np.random.default_rng(3)
    env = CoinGathererEnv()
    env.reset(seed=3)
    for _ in range(20):
        state = _random_state(rng)
        env.set_state(state)
        np.testing.assert_array_equal(env.get_state(), state)
        actions = rng.integers(4, size=60)
        first = [env.step(a) for a in actions]
        snapshot_mid = env.get_state()
        env.set_state(state)
        second = [env.step(a) for a in actions]
        for a, b in zip(first, second):
            np.testing.assert_array_equal(a[0], b[0])
            assert a[1:4] == b[1:4]
        np.testing.assert_array_equal(env.get_state(), snapshot_mid)


def test_set_state_rejects_inconsistent_states():
    env = CoinGathererEnv()
    with pytest.raises(ValueError, match="shape"):
        env.set_state([1, 1, 0])
    with pytest.raises(ValueError, match=r"\(0, 0\) is not a free tile"):
        env.set_state(_state(0, 0))
    bad = _state(1, 1, picked=(1, 0, 0, 0, 0, 0))
    bad[-1] = 0
    with pytest.raises(ValueError, match="delivered count"):
        env.set_state(bad)
    with pytest.raises(ValueError, match="action must be in 0..3"):
        env.step(4)


def test_rgb_array_render():
    env = CoinGathererEnv(render_mode="rgb_array")
    env.reset(seed=0)
    env.set_state(_state(6, 4))
    image = env.render()
    assert image.shape == (46 * 4, 68 * 4, 3) and image.dtype == np.uint8
    assert image[6 * 4 + 1, 4 * 4 + 1].tolist() == [220, 40, 40]  # agent
    assert image[6 * 4 + 1, 5 * 4 + 1].tolist() == [240, 200, 30]  # coin 0 still there
    assert image[0, 0].tolist() == [60, 60, 60]  # wall
    env.step(E)
    assert env.render()[6 * 4 + 1, 4 * 4 + 1].tolist() != [240, 200, 30]
    assert CoinGathererEnv().render() is None


# -- batched env ------------------------------------------------------------------------------


def test_batch_is_a_batched_env_and_seeded():
    batch = CoinGathererVectorEnv(8, seed=5)
    assert isinstance(batch, VectorEnv)
    assert batch.observations().shape == (8, 9)
    np.testing.assert_array_equal(batch.observations(), CoinGathererVectorEnv(8, seed=5).observations())
    assert batch.observation_space.contains(batch.observations()[0])
    state = batch.get_state(3)
    assert state.shape == (STATE_SIZE,)
    obs = batch.reset_at(np.array([1, 2]))
    assert obs.shape == (2, 9)


@pytest.mark.slow  # several seconds
def test_batch_equals_single_env_step_for_step():
    rng = np.random.default_rng(11)
    k = 24
    batch = CoinGathererVectorEnv(k, seed=0)
    singles = [CoinGathererEnv() for _ in range(k)]
    for i, env in enumerate(singles):
        state = _random_state(rng)
        np.testing.assert_array_equal(batch.set_state(i, state), env.set_state(state))
    total_reward = 0.0
    terminations = 0
    for _ in range(1500):
        actions = rng.integers(4, size=k)
        mask = rng.random(k) < 0.8
        obs, rewards, terminated = batch.step(actions, mask)
        for i, env in enumerate(singles):
            if mask[i]:
                o, r, term, _, _ = env.step(actions[i])
            else:
                o, r, term = env._obs(), 0.0, False
            np.testing.assert_array_equal(obs[i], o)
            assert rewards[i] == r and terminated[i] == term
            np.testing.assert_array_equal(batch.get_state(i), env.get_state())
        total_reward += rewards.sum()
        done = np.flatnonzero(terminated)
        terminations += len(done)
        if len(done):
            new_obs = batch.reset_at(done)
            for j, i in enumerate(done):
                np.testing.assert_array_equal(singles[i].set_state(batch.get_state(i)), new_obs[j])
        # occasionally teleport a copy to a random state to exercise pickups and deliveries
        i = rng.integers(k)
        if rng.random() < 0.05:
            state = _random_state(rng)
            batch.set_state(i, state)
            singles[i].set_state(state)
    assert total_reward >= 10 and terminations >= 3


def test_batch_rejects_bad_actions():
    batch = CoinGathererVectorEnv(3, seed=0)
    with pytest.raises(ValueError, match="one entry per copy"):
        batch.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match="0..3"):
        batch.step(np.array([0, 7, 0]))
    # an out-of-range action of an unmasked copy is ignored
    before = batch.observations()
    obs, rewards, terminated = batch.step(np.array([0, 7, 0]), np.array([False, False, False]))
    np.testing.assert_array_equal(obs, before)
    assert not rewards.any() and not terminated.any()


# -- heat map ---------------------------------------------------------------------------------


def test_heatmap_from_trajectories_and_positions(tmp_path):
    trajectory = Trajectory.from_arrays(
        [0, 1], np.array([[14, 50, 0] + [0] * 6, [21, 5, 0] + [0] * 6, [6, 5, 1, 1] + [0] * 5])
    )
    counts = visitation_counts([trajectory, trajectory])
    assert counts.sum() == 6 and counts[14, 50] == 2 and counts[6, 5] == 2
    path = plot_heatmap([trajectory], tmp_path / "heat.png", title="test")
    assert path.exists() and path.stat().st_size > 5000
    positions = np.random.default_rng(0).integers((1, 1), (44, 66), size=(500, 2))
    path2 = plot_heatmap(positions, tmp_path / "sub" / "heat2.png")
    import matplotlib.image as mpimg

    image = mpimg.imread(path2)
    assert image.ndim == 3 and image[..., :3].std() > 0.05  # not a blank image
    with pytest.raises(ValueError, match="outside"):
        visitation_counts(np.array([[50, 2]]))
