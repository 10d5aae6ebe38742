"""Random robot poses on the free tiles of the Maze-bot mazes, shared by the MuJoCo benchmarks
(``bench_maze_physics.py``, ``bench_maze_robot.py``)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from asa_plugin.envs.maze_bot import TILE, load_mazes

MAZES = load_mazes()


def add_random_poses(
    out: list[Any],
    rng: np.random.Generator,
    count: int,
    gap: Callable[[int, float, float], float],
    pose: Callable[[int, float, float, float], Any],
) -> list[Any]:
    """Append ``pose(maze, x, y, yaw)`` to ``out`` until it holds ``count``: a random free tile
    of a random maze, a point within 0.3 tiles of its centre where ``gap(maze, x, y)`` (the
    bumper's distance to the nearest wall) is not negative and, for every other pose, below
    1 cm, heading a 90-degree class +- 15 degrees. A tile with no such point in 200 draws is
    passed over. Returns ``out``."""
    while len(out) < count:
        maze = int(rng.integers(len(MAZES)))
        layout = MAZES[maze]
        free = [(r, c) for r in range(layout.rows) for c in range(layout.cols)
                if not layout.is_wall(r, c)]
        cx, cy = layout.tile_center(*free[int(rng.integers(len(free)))])
        near = len(out) % 2 == 0
        for _ in range(200):
            x, y = cx + rng.uniform(-0.3, 0.3) * TILE, cy + rng.uniform(-0.3, 0.3) * TILE
            g = gap(maze, x, y)
            if g >= 0 and (not near or g < 0.01):
                break
        else:
            continue
        yaw = int(rng.integers(4)) * math.pi / 2 + math.radians(rng.uniform(-15, 15))
        out.append(pose(maze, x, y, yaw))
    return out
