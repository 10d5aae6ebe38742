"""The bundled environment suites, registered through the ``asa_plugin`` entry-point group
exactly as a third-party suite would be (``[project.entry-points.asa_plugin] envs = ...``).

The suites are registered by import path with their parameter models from pydantic-only
modules (``*_params.py``): listing the plugins or validating a spec imports neither numba,
MuJoCo nor minigrid; a run imports the suite it builds. Maze-bot's and MiniGrid DoorKey's
suites import without their env's package (building one fails with a clear error naming the
extra, ``asa-plugin[mujoco]`` or ``asa-plugin[minigrid]``, when it is not installed), so every
suite is always listed. Each names ``options`` as its default adapter: the adapter of a spec
that writes no ``adapter.kind``."""

from __future__ import annotations

from asa_plugin.envs import COIN_GATHERER_ID, MAZE_BOT_ID, MINIGRID_DOORKEY_ID
from asa_plugin.envs.coin_gatherer_params import CoinGathererSuiteParams
from asa_plugin.envs.maze_bot_params import MazeBotSuiteParams
from asa_plugin.envs.minigrid_params import MiniGridDoorKeySuiteParams
from asa_plugin.plugins.hookspecs import hookimpl


@hookimpl
def asa_register_envs(register):
    register(COIN_GATHERER_ID, "asa_plugin.envs.coin_gatherer_suite:CoinGathererSuite",
             params=CoinGathererSuiteParams,
             description="68x46 coin gridworld, 17 skills (#14, #15 left out)",
             default_adapter="options")
    register(MAZE_BOT_ID, "asa_plugin.envs.maze_bot_suite:MazeBotSuite", params=MazeBotSuiteParams,
             description="MuJoCo maze robot with LIDAR, no turn-right skill",
             default_adapter="options")
    register(MINIGRID_DOORKEY_ID, "asa_plugin.envs.minigrid_suite:MiniGridDoorKeySuite",
             params=MiniGridDoorKeySuiteParams,
             description="MiniGrid's DoorKey (minigrid package), no walk-to-goal option",
             default_adapter="options")
