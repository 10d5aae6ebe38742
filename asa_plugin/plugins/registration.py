"""What the registry records: one :class:`Registration` per strategy a plugin registered, one
:class:`Unavailable` per strategy it had to skip, and the errors of plugins and registrations.

A registration's factory registered by import path (``"module:attr"``) is imported by
:attr:`Registration.factory` on first use (:func:`load_factory`), with a message naming the
strategy, its plugin and the cause when that fails.
"""

from __future__ import annotations

import difflib
import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import BaseModel

from asa_plugin.errors import AsaError


class PluginError(AsaError):
    """A plugin could not be loaded, or registered something invalid."""


class RegistryError(PluginError):
    """A registration is invalid or a strategy name is unknown."""


# ---- records --------------------------------------------------------------------------------

#: ``"package.module:attr"`` (``attr`` may be dotted, e.g. ``Class.from_params``)
FACTORY_PATH = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")


@dataclass(frozen=True)
class Registration:
    """One strategy made available by a plugin.

    Attributes:
        role: one of :data:`asa_plugin.plugins.hookspecs.ROLES`.
        name: the ``kind`` users write in YAML.
        target: what the plugin registered as the factory: the callable, or its import path
            ``"module:attr"`` (imported on first use of :attr:`factory`).
        params: pydantic model of the parameters (without ``kind``), or ``None``.
        description: one line shown by ``asa plugins``.
        plugin: name of the plugin in the plugin manager.
        distribution: installed distribution that provides the plugin ("" if none).
        version: version of that distribution ("" if none).
        options: the role's registration options the plugin gave (:attr:`Role.options`, e.g.
            an env suite's ``default_adapter``).
    """

    role: str
    name: str
    target: Callable[..., Any] | str
    params: type[BaseModel] | None
    description: str
    plugin: str
    distribution: str = ""
    version: str = ""
    options: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False)

    @property
    def lazy(self) -> bool:
        """True when the factory was registered by import path (imported on first use)."""
        return isinstance(self.target, str)

    @property
    def module(self) -> str:
        """The module that defines the factory, named without importing it."""
        if isinstance(self.target, str):
            return self.target.partition(":")[0]
        return getattr(self.target, "__module__", "") or ""

    @property
    def factory(self) -> Callable[..., Any]:
        """The callable that builds the strategy (see ``docs/architecture.md`` for each role's
        call); a factory registered by path is imported here, on first use.

        Raises:
            PluginError: the module cannot be imported, lacks the attribute, or the attribute
                is not callable; the message names the plugin, the path and the cause.
        """
        if not isinstance(self.target, str):
            return self.target
        return load_factory(self)

    @property
    def source(self) -> str:
        """``distribution (version)``, or ``plugin`` when not installed from a distribution."""
        if self.distribution:
            return f"{self.distribution} ({self.version})" if self.version else self.distribution
        return f"plugin {self.plugin}"


@dataclass(frozen=True)
class Unavailable:
    """A strategy (or a whole module of them) a plugin could not register, and why."""

    role: str
    what: str
    reason: str
    plugin: str


def load_factory(reg: Registration) -> Callable[..., Any]:
    """Import ``reg.target`` (``"module:attr"``); modules are cached by ``sys.modules``."""
    path = str(reg.target)
    module_name, _, attr = path.partition(":")
    where = (f"{reg.role} {reg.name!r} of plugin {reg.plugin!r} ({reg.source}), factory "
             f"{path!r}")
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as exc:  # re-raised with the strategy and plugin named
        raise PluginError(
            f"could not import {module_name} for {where}: {type(exc).__name__}: {exc}. Install "
            f"what the module needs, or choose another {reg.role} kind."
        ) from exc
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(
                f"{where}: {module_name} has no attribute {attr!r}; fix the path given to "
                "register() (\"module:attr\")."
            )
        obj = getattr(obj, part)
    if not callable(obj):
        raise PluginError(f"{where}: {path} is a {type(obj).__name__}, not a callable; register "
                          "a class or function.")
    return obj


def did_you_mean(word: str, choices: list[str] | tuple[str, ...]) -> str:
    """``"; did you mean 'x'?"`` for the closest choice, or ``""``."""
    close = difflib.get_close_matches(str(word), list(choices), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""
