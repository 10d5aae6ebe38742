"""Checks of what envs and plugins hand the host, made where their output enters it.

An env's observations and rewards, a skill reward's ``(rewards, success)``, an integrator's grown
head: a wrong shape, a wrong type or a NaN in any of them used to surface much later, as an
SB3, torch or ``IndexError`` traceback far from its cause. The host checks them where it reads
them and raises :class:`PluginOutputError`, whose message names the object that returned the
value (class and module), the call, the offending entry and what to do; the runner adds the
plugin and the spec entry it was built from (``asa_plugin.run.loop``).

The checks sit on the sampler's hot path, so each has a cheap test for the common case (a shape
compare, a dtype kind and one vectorised ``np.isfinite(x).all()`` over the whole array) and only
looks for the offending entry, to name it, once that test has failed.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from asa_plugin.errors import AsaError

#: dtype kinds the host accepts as numbers (bool, signed and unsigned int, float)
NUMERIC_KINDS = "biuf"


class PluginOutputError(AsaError, ValueError):
    """An env or a plugin returned a value the host cannot use; ``role`` is the spec section
    whose component returned it (``env``, ``reward``, ``integrator``...)."""

    def __init__(self, message: str, role: str):
        super().__init__(message)
        self.role = role


def describe(obj: Any) -> str:
    """``Class (module)`` of ``obj``: what the messages name."""
    cls = type(obj)
    return f"{cls.__qualname__} ({cls.__module__})"


def show(value: Any) -> str:
    """A number as the messages print it: ``nan``, ``inf``, ``-inf`` or its repr."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return repr(value)[:60]
    return repr(x) if math.isfinite(x) else str(x)


def numeric(value: Any, *, role: str, who: str, what: str, shape: tuple[int, ...],
            fix: str) -> np.ndarray:
    """``value`` as an array of ``shape`` and a numeric dtype, or a :class:`PluginOutputError`
    naming ``who`` returned ``what``."""
    try:
        array = np.asarray(value)
    except Exception as exc:  # noqa: BLE001 - e.g. a ragged list: say what came back
        raise PluginOutputError(f"{who} returned {what} that is not an array ({type(exc).__name__}"
                                f": {exc}); {fix}", role) from None
    if array.dtype.kind not in NUMERIC_KINDS:
        raise PluginOutputError(f"{who} returned {what} of dtype {array.dtype} "
                                f"({type(value).__name__}); {fix}", role)
    if array.shape != shape:
        raise PluginOutputError(f"{who} returned {what} of shape {array.shape}, expected "
                                f"{shape}; {fix}", role)
    return array


def require_finite(array: np.ndarray, *, role: str, who: str, what: str, fix: str,
                   rows: np.ndarray | None = None, row_name: str = "copy") -> None:
    """Raise a :class:`PluginOutputError` naming the first non-finite entry of ``array``
    (numeric). ``rows``: only these rows matter (an env's idle copies may hold anything)."""
    if array.dtype.kind != "f" or np.isfinite(array).all():
        return
    bad = ~np.isfinite(array)
    if rows is not None:
        keep = np.zeros(array.shape[0], dtype=bool)
        keep[rows] = True
        bad &= keep.reshape((-1,) + (1,) * (array.ndim - 1))
    where = np.argwhere(bad)
    if not where.size:
        return
    first = tuple(int(i) for i in where[0])
    n_rows = np.unique(where[:, 0]).size if array.ndim > 1 else where.shape[0]
    entry = f"{row_name} {first[0]}" + (f", dimension {first[1]}" if len(first) == 2 else
                                        f", entry {list(first[1:])}" if len(first) > 2 else "")
    count = f"{where.shape[0]} non-finite value{'s' if where.shape[0] != 1 else ''}"
    if array.ndim > 1:
        count += f" in {n_rows} {row_name}{'s' if n_rows != 1 else ''}"
    raise PluginOutputError(f"{who} returned {what} with a non-finite value: {entry} is "
                            f"{show(array[first])} ({count}); {fix}", role)


# -- the env: observations and rewards ---------------------------------------------------------

ENV_OBS_FIX = ("an env must return finite numbers, one observation row per copy: fix the env "
               "(e.g. a division by zero or an unstable simulation step), or end the episode "
               "(terminated) before its state becomes invalid")
ENV_REWARD_FIX = ("an env must return one finite reward per copy: fix the env's reward (e.g. a "
                  "log of 0 or a division by zero), or clip it")


def check_env_observations(env: Any, call: str, obs: Any, shape: tuple[int, ...],
                           rows: np.ndarray | None = None) -> np.ndarray:
    """``obs`` returned by ``env.<call>`` as an array of ``shape``, finite in ``rows``."""
    who = f"the env {describe(env)}, {call},"
    array = numeric(obs, role="env", who=who, what="observations", shape=shape, fix=ENV_OBS_FIX)
    require_finite(array, role="env", who=who, what="observations", fix=ENV_OBS_FIX, rows=rows)
    return array


def check_env_rewards(env: Any, call: str, rewards: Any, n: int,
                      rows: np.ndarray | None = None) -> np.ndarray:
    """``rewards`` returned by ``env.<call>`` as an array ``(n,)``, finite in ``rows``."""
    who = f"the env {describe(env)}, {call},"
    array = numeric(rewards, role="env", who=who, what="rewards", shape=(n,),
                    fix=ENV_REWARD_FIX)
    require_finite(array, role="env", who=who, what="rewards", fix=ENV_REWARD_FIX, rows=rows)
    return array


def check_env_flags(env: Any, call: str, flags: Any, n: int) -> np.ndarray:
    """``terminated`` flags returned by ``env.<call>`` as a bool array ``(n,)``."""
    who = f"the env {describe(env)}, {call},"
    return numeric(flags, role="env", who=who, what="terminated flags", shape=(n,),
                   fix="an env must return one terminated flag (bool) per copy").astype(bool)


# -- the skill reward --------------------------------------------------------------------------

REWARD_FIX = ("a skill reward must return (rewards float (k,), success bool (k,)) for k "
              "transitions, rewards finite (see asa_plugin.contracts.protocols.SkillReward)")


def check_skill_reward(reward: Any, result: Any, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``reward(...)``'s result as ``(rewards float32 (k,), success bool (k,))``, checked;
    finiteness is checked on the float32 rewards the learner gets."""
    who = f"the skill reward {describe(reward)}"
    if not isinstance(result, (tuple, list)) or len(result) != 2:
        what = (f"a {type(result).__name__} of {len(result)}" if isinstance(result, (tuple, list))
                else f"{type(result).__name__} {result!r:.60}")
        raise PluginOutputError(f"{who} returned {what}; {REWARD_FIX}", "reward")
    rewards = numeric(result[0], role="reward", who=who, what="rewards", shape=(k,),
                      fix=REWARD_FIX)
    with np.errstate(over="ignore"):  # beyond the float32 range: inf, refused below
        rewards = rewards.astype(np.float32, copy=False)
    require_finite(rewards, role="reward", who=who, what="rewards", fix=REWARD_FIX,
                   row_name="transition")
    success = numeric(result[1], role="reward", who=who, what="success flags", shape=(k,),
                      fix=REWARD_FIX)
    if success.dtype != bool:
        if not np.isin(success, (0, 1)).all():
            i = int(np.flatnonzero(~np.isin(success, (0, 1)))[0])
            raise PluginOutputError(f"{who} returned success flags of dtype {success.dtype} "
                                    f"with transition {i} = {show(success[i])}, neither 0 nor 1; "
                                    f"{REWARD_FIX}", "reward")
        success = success.astype(bool)
    return rewards, success


# -- weights before they are checkpointed ------------------------------------------------------

#: containers longer than this are not searched for networks (rollouts, trajectories, buffers)
_MAX_ITEMS = 256


def _key(key: Any) -> str:
    """A dict key as a path shows it: the repr of a plain key, the type of any other (an
    optimizer's state is keyed by parameters, whose repr prints every value)."""
    plain = isinstance(key, (str, int, float, bool, type(None)))
    return repr(key) if plain else f"<{type(key).__name__}>"


def _networks(obj: Any, path: str, seen: set[int], depth: int):
    """``(path, module or parameter)`` of the torch networks reachable from ``obj`` through
    attributes, lists, tuples and dicts, at most ``depth`` levels down."""
    import torch

    if id(obj) in seen:
        return
    seen.add(id(obj))
    if isinstance(obj, (torch.nn.Module, torch.nn.Parameter)):
        yield path, obj
        return
    if depth == 0 or isinstance(obj, (str, bytes, int, float, bool, np.ndarray, np.generic,
                                      torch.Tensor, type)):
        return
    if isinstance(obj, dict):
        items = ([(f"{path}[{_key(k)}]", v) for k, v in obj.items()]
                 if len(obj) <= _MAX_ITEMS else [])
    elif isinstance(obj, (list, tuple)):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(obj)] if len(obj) <= _MAX_ITEMS else []
    else:
        attributes = getattr(obj, "__dict__", None)
        if not isinstance(attributes, dict) or type(obj).__module__ == "builtins":
            return
        items = [(f"{path}.{k}", v) for k, v in attributes.items()]
    for where, value in items:
        yield from _networks(value, where, seen, depth - 1)


def networks(obj: Any, name: str, depth: int = 5) -> list[tuple[str, Any]]:
    """``(path, module or parameter)`` of every torch network reachable from ``obj`` (``name``
    starts each path). The walk visits every object below ``obj`` (tens of thousands for an
    SB3-based adapter, ~50 ms): a caller that checks the same networks often keeps the list."""
    return list(_networks(obj, name, set(), depth))


def non_finite_parameters(obj: Any, name: str, depth: int = 5,
                          found_networks: list[tuple[str, Any]] | None = None) -> list[str]:
    """Every parameter of the torch networks reachable from ``obj`` (an adapter, its skills)
    that holds a NaN or an infinity, as ``"<path> parameter <name>: <count> non-finite values
    (e.g. nan)"``; ``name`` starts each path. One ``isfinite`` per parameter tensor.
    ``found_networks``: the list :func:`networks` gave for ``obj``, to skip the walk."""
    import torch

    found = []
    for path, net in (found_networks if found_networks is not None
                      else _networks(obj, name, set(), depth)):
        named = net.named_parameters() if isinstance(net, torch.nn.Module) else [("", net)]
        for pname, param in named:
            if not param.is_floating_point() or bool(torch.isfinite(param).all()):
                continue
            bad = param.detach().reshape(-1)[~torch.isfinite(param.detach().reshape(-1))]
            label = f"{path} parameter {pname}" if pname else f"{path} (a parameter)"
            found.append(f"{label}: {bad.numel()} non-finite value"
                         f"{'s' if bad.numel() != 1 else ''} (e.g. {float(bad[0])})")
    return found
