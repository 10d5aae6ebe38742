"""Environments of the paper's experiments (installed as ``asa_plugin.envs``).

Importing this package registers the gymnasium ids ``asa/CoinGatherer-v0``,
``asa/MazeBot-v0`` and ``asa/MiniGridDoorKey-v0`` (MiniGrid's DoorKey, ``asa-plugin[minigrid]``)
without importing gymnasium itself (which would bring numpy into
``asa plugins`` and ``asa validate``): when gymnasium is already imported they are registered
at once, otherwise the moment gymnasium finishes importing. ``register_gymnasium_envs`` (also
the ``gymnasium.envs`` entry point) registers them directly.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import sys
from typing import Any

COIN_GATHERER_ID = "asa/CoinGatherer-v0"
MAZE_BOT_ID = "asa/MazeBot-v0"
MINIGRID_DOORKEY_ID = "asa/MiniGridDoorKey-v0"


def register_gymnasium_envs() -> None:
    """Register the bundled envs with gymnasium (idempotent)."""
    import gymnasium as gym

    if COIN_GATHERER_ID not in gym.registry:
        gym.register(
            id=COIN_GATHERER_ID,
            entry_point="asa_plugin.envs.coin_gatherer:CoinGathererEnv",
            max_episode_steps=None,
        )
    if MAZE_BOT_ID not in gym.registry:
        gym.register(
            id=MAZE_BOT_ID,
            entry_point="asa_plugin.envs.maze_bot:MazeBotEnv",
            max_episode_steps=None,
        )
    if MINIGRID_DOORKEY_ID not in gym.registry:  # minigrid is imported only when it is made
        gym.register(
            id=MINIGRID_DOORKEY_ID,
            entry_point="asa_plugin.envs.minigrid_suite:MiniGridDoorKeyEnv",
            max_episode_steps=None,
        )


class _LoaderThenRegister(importlib.abc.Loader):
    """Gymnasium's own loader, followed by :func:`register_gymnasium_envs` once it has run.

    Every other attribute (resource readers, ``is_package``, ...) is the wrapped loader's, and
    the module is handed its own loader back before it runs.
    """

    def __init__(self, loader: Any) -> None:
        self._loader = loader

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> Any:
        return self._loader.create_module(spec)

    def exec_module(self, module: Any) -> None:
        # the module keeps its own loader: the wrapper is only there for this one call
        module.__loader__ = self._loader
        if getattr(module, "__spec__", None) is not None:
            module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        register_gymnasium_envs()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._loader, name)


class _RegisterWhenGymnasiumLoads(importlib.abc.MetaPathFinder):
    """One-shot finder: on the first ``import gymnasium`` it steps aside, lets the other finders
    locate gymnasium, and wraps that module's loader in :class:`_LoaderThenRegister`."""

    def find_spec(self, fullname: str, path: Any = None, target: Any = None) -> Any:
        if fullname != "gymnasium":
            return None
        _remove_hook()
        for finder in sys.meta_path:
            find_spec = getattr(finder, "find_spec", None)
            spec = find_spec(fullname, path, target) if find_spec is not None else None
            if spec is not None:
                if spec.loader is not None and hasattr(spec.loader, "exec_module"):
                    spec.loader = _LoaderThenRegister(spec.loader)
                return spec
        return None


def _remove_hook() -> None:
    sys.meta_path[:] = [f for f in sys.meta_path if not isinstance(f, _RegisterWhenGymnasiumLoads)]


if "gymnasium" in sys.modules:
    register_gymnasium_envs()
elif not any(isinstance(f, _RegisterWhenGymnasiumLoads) for f in sys.meta_path):
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())
