"""The bundled environment suites, registered through the ``asa_plugin`` entry-point group
exactly as a third-party suite would be (``[project.entry-points.asa_plugin] envs = ...``).

Maze-bot's suite imports without MuJoCo (the env is built only when a run asks for it, with a
clear error if ``asa-plugin[mujoco]`` is not installed), so both suites are always listed."""

from __future__ import annotations

from asa_plugin.envs import COIN_GATHERER_ID, MAZE_BOT_ID
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite, CoinGathererSuiteParams
from asa_plugin.envs.maze_bot_suite import MazeBotSuite, MazeBotSuiteParams
from asa_plugin.hookspecs import hookimpl


@hookimpl
def asa_register_envs(register):
    register(COIN_GATHERER_ID, CoinGathererSuite, params=CoinGathererSuiteParams,
             description="68x46 coin gridworld, 17 skills (#14, #15 left out)")
    register(MAZE_BOT_ID, MazeBotSuite, params=MazeBotSuiteParams,
             description="MuJoCo maze robot with LIDAR, no turn-right skill")
