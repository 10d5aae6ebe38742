"""Plugin manager and strategy registry.

The plugin manager (pluggy) holds every plugin installed through the ``asa_plugin``
entry-point group: this distribution's own three (the core strategies of
:mod:`asa_plugin.builtins`, the bundled adapters and the bundled env suites) first, then the
third parties'. The :class:`Registry` asks each
plugin's registration hooks for its strategies and keeps, per role, one :class:`Registration`
per name (the ``kind`` of a YAML spec). The spec models of :mod:`asa_plugin.spec.models` and
:meth:`Registry.build` are both derived from it, so third-party strategies validate and build
exactly like built-ins.

A registration holds the strategy's parameter model and its factory, either the callable itself
or an import path ``"module:attr"`` that is imported only when :meth:`Registry.build` (or
:attr:`Registration.factory`) first needs it. The built-ins register their torch, SB3 and MuJoCo
strategies by path, so validating a spec, printing its schema or listing the plugins imports
only their parameter models (pydantic), and a run imports what it builds.

Typical use::

    registry = get_registry()
    detector = registry.build("detector", {"kind": "trie", "min_count": 5})
"""

from __future__ import annotations

import importlib
import importlib.metadata
import logging
from collections.abc import Callable, Mapping
from typing import Any

import pluggy
from pydantic import BaseModel, ValidationError

from asa_plugin.plugins import hookspecs
from asa_plugin.plugins.registration import (
    FACTORY_PATH,
    PluginError,
    Registration,
    RegistryError,
    Unavailable,
    did_you_mean,
)
from asa_plugin.plugins.roles import ROLE_TABLE, Role

logger = logging.getLogger(__name__)

ENTRY_POINT_GROUP = "asa_plugin"
BUILTIN_PLUGIN_NAME = "asa_plugin.builtins"
BUILTIN_DISTRIBUTION = "asa-plugin"


# ---- plugin manager ------------------------------------------------------------------------

_plugin_manager: pluggy.PluginManager | None = None
_distributions: dict[str, tuple[str, str]] = {}  # plugin name -> (distribution, version)
_registry: Registry | None = None
_registry_key: tuple[int, ...] | None = None


def _entry_points_in_order() -> list[tuple[Any, str, str]]:
    """``(entry point, distribution, version)`` of every ``asa_plugin`` entry point, this
    distribution's first (its plugins register before third parties'), each distribution once
    (the first found on ``sys.path``).

    ``importlib.metadata.entry_points`` reads only the ``entry_points.txt`` of the installed
    distributions, not every one's full metadata (which kept ``asa`` waiting a second), and each
    providing distribution's metadata is parsed once.
    """
    found: dict[int, tuple[str, str]] = {}  # id(distribution) -> (name, version)

    def name_version(ep: Any) -> tuple[str, str]:
        dist = getattr(ep, "dist", None)
        if dist is None:
            return "", ""
        if id(dist) not in found:
            meta = dist.metadata
            found[id(dist)] = (meta["name"] or "", meta["version"] or "")
        return found[id(dist)]

    rows = [(ep, *name_version(ep)) for ep in importlib.metadata.entry_points(
        group=ENTRY_POINT_GROUP)]
    return sorted(rows, key=lambda row: row[1] != BUILTIN_DISTRIBUTION)


def _load_entry_points(pm: pluggy.PluginManager) -> None:
    """Register every plugin of the ``asa_plugin`` entry-point group.

    Same semantics as ``pm.load_setuptools_entrypoints("asa_plugin")`` (one plugin per entry
    point, blocked or already registered names skipped), but a plugin whose import fails
    raises :class:`PluginError` naming the entry point and its distribution.
    """
    for ep, dist_name, version in _entry_points_in_order():
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        dist_name = dist_name or "?"
        try:
            plugin = ep.load()
        except Exception as exc:  # re-raised with the plugin name
            raise PluginError(
                f"Could not load asa-plugin plugin {ep.name!r} (entry point "
                f"{ep.name} = {ep.value!r} in group {ENTRY_POINT_GROUP!r} of distribution "
                f"{dist_name} {version}): {type(exc).__name__}: {exc}. Fix the plugin "
                f"or uninstall it with `pip uninstall {dist_name}`."
            ) from exc
        pm.register(plugin, name=ep.name)
        _distributions[ep.name] = (dist_name, version)


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager (created on first use).

    Registers every ``asa_plugin`` entry point, this distribution's first. Lifecycle hooks are
    called through it, e.g. ``get_plugin_manager().hook.asa_iteration_end(iteration=i,
    metrics=m)``.
    """
    global _plugin_manager
    if _plugin_manager is None:
        pm = pluggy.PluginManager(hookspecs.PROJECT_NAME)
        pm.add_hookspecs(hookspecs)
        _load_entry_points(pm)
        if pm.get_plugin(BUILTIN_PLUGIN_NAME) is None:
            logger.warning(
                "asa-plugin: the %r entry points were not found (is the package installed? "
                "`pip install -e .` in a checkout); no built-in strategy is registered",
                ENTRY_POINT_GROUP,
            )
        _plugin_manager = pm
    return _plugin_manager


def get_registry() -> Registry:
    """The registry of the current plugin manager.

    Cached; rebuilt automatically when plugins were registered or unregistered since.
    """
    global _registry, _registry_key
    pm = get_plugin_manager()
    key = tuple(sorted(id(p) for p in pm.get_plugins()))
    if _registry is None or key != _registry_key:
        _registry = Registry.from_plugin_manager(pm)
        _registry_key = key
    return _registry


def reset_registry() -> None:
    """Forget the plugin manager and registry (tests; after installing a plugin at runtime)."""
    global _plugin_manager, _registry, _registry_key
    _plugin_manager = None
    _registry = None
    _registry_key = None
    _distributions.clear()


def plugin_distribution(name: str) -> tuple[str, str]:
    """``(distribution, version)`` that installed the plugin ``name`` (``("", "")`` if none)."""
    get_plugin_manager()
    return _distributions.get(name, ("", ""))


# ---- registry ------------------------------------------------------------------------------


class Registrar:
    """The ``register`` callback handed to one plugin's registration hook for one role.

    ``register(name, factory, params=None, description="", **options)`` adds a strategy
    (``options``: the role's registration options, e.g. an env suite's
    ``default_adapter="options"``, the adapter kind of a spec that names none); ``factory`` is
    the callable, or its import path ``"module:attr"`` to import it only when a run builds the
    strategy (then ``params`` should come from a module that imports nothing heavy, and the
    description is best given: without importing the factory it cannot come from its
    docstring);
    ``register.unavailable(what, reason)`` records one the plugin had to skip (for example an
    optional module that failed to import); ``asa plugins`` lists those with the reason.
    """

    def __init__(self, registry: Registry, role: str, plugin: str) -> None:
        self._registry = registry
        self.role = role
        self.plugin = plugin
        self._options = registry.role(role).options

    def __call__(
        self,
        name: str,
        factory: Callable[..., Any] | str,
        params: type[BaseModel] | None = None,
        description: str = "",
        **options: Any,
    ) -> None:
        dist, version = _distributions.get(self.plugin, ("", ""))
        where = f"plugin {self.plugin!r}"
        for option, value in options.items():
            if option not in self._options:
                allowed = ", ".join(self._options) or "none"
                raise RegistryError(
                    f"{where}: register() of {self.role} {name!r} got the unknown keyword "
                    f"{option!r}{did_you_mean(option, self._options)} (a {self.role} takes "
                    f"name, factory, params, description; options: {allowed})")
            if value is not None and not (isinstance(value, str) and value):
                raise RegistryError(f"{where}: {option} of {self.role} {name!r} must be a "
                                    f"non-empty string (a kind) or None, not {value!r}")
        if not isinstance(name, str) or not name:
            raise RegistryError(f"{where}: a {self.role} name must be a non-empty string, "
                                f"not {name!r}")
        if isinstance(factory, str):
            if not FACTORY_PATH.match(factory):
                raise RegistryError(
                    f"{where}: the factory path {factory!r} of {self.role} {name!r} must read "
                    "'package.module:attr', e.g. 'my_package.detectors:MyDetector'"
                )
        elif not callable(factory):
            raise RegistryError(f"{where}: the factory of {self.role} {name!r} must be callable "
                                f"or a 'module:attr' import path, not {factory!r}")
        if params is not None:
            if not (isinstance(params, type) and issubclass(params, BaseModel)):
                raise RegistryError(
                    f"{where}: params of {self.role} {name!r} must be a pydantic BaseModel "
                    f"class or None, not {params!r}"
                )
            if "kind" in params.model_fields:
                raise RegistryError(
                    f"{where}: params model {params.__name__} of {self.role} {name!r} must not "
                    f"declare a 'kind' field; the registry adds it. Remove the field."
                )
        if not description and not isinstance(factory, str):  # a path stays unimported
            doc = (getattr(factory, "__doc__", None) or "").strip()
            description = doc.splitlines()[0] if doc else ""
        self._registry._add(
            Registration(self.role, name, factory, params, description, self.plugin, dist,
                         version, {k: v for k, v in options.items() if v is not None})
        )

    def unavailable(self, what: str, reason: str) -> None:
        """Record that ``what`` (a strategy or module) could not be registered, and why."""
        logger.warning("asa-plugin: plugin %r skipped %s %s: %s", self.plugin, self.role, what,
                       reason)
        self._registry.unavailable.append(Unavailable(self.role, what, reason, self.plugin))


class Registry:
    """Every registered strategy, by role and name; ``roles`` is the role table it keeps
    (:data:`asa_plugin.plugins.roles.ROLE_TABLE` unless given)."""

    def __init__(self, roles: tuple[Role, ...] = ROLE_TABLE) -> None:
        self.roles: tuple[Role, ...] = tuple(roles)
        self._role: dict[str, Role] = {role.name: role for role in self.roles}
        self._by_role: dict[str, dict[str, Registration]] = {r.name: {} for r in self.roles}
        self.unavailable: list[Unavailable] = []

    @classmethod
    def from_plugin_manager(cls, pm: pluggy.PluginManager) -> Registry:
        """Call every plugin's registration hooks, one plugin at a time."""
        registry = cls()
        for role, hook_name in ((r.name, r.hook) for r in registry.roles):
            hook = getattr(pm.hook, hook_name)
            # pluggy returns implementations last-registered first; register in plugin order.
            for impl in reversed(hook.get_hookimpls()):
                registrar = Registrar(registry, role, impl.plugin_name)
                try:
                    impl.function(registrar)
                except PluginError:
                    raise
                except Exception as exc:  # re-raised with the plugin name
                    dist, version = _distributions.get(impl.plugin_name, ("", ""))
                    origin = f" (distribution {dist} {version})" if dist else ""
                    raise PluginError(
                        f"Plugin {impl.plugin_name!r}{origin} failed in hook {hook_name}: "
                        f"{type(exc).__name__}: {exc}"
                    ) from exc
        return registry

    def _add(self, reg: Registration) -> None:
        existing = self._by_role[reg.role].get(reg.name)
        if existing is not None:
            raise RegistryError(
                f"{reg.role} {reg.name!r} is registered twice: by plugin {existing.plugin!r} "
                f"({existing.source}) and by plugin {reg.plugin!r} ({reg.source}). Each "
                f"{reg.role} name must be unique; rename one of them or uninstall one plugin."
            )
        self._by_role[reg.role][reg.name] = reg

    # -- queries --

    def role(self, name: str) -> Role:
        """The record of role ``name``; :class:`RegistryError` with a suggestion."""
        self._roles(name)
        return self._role[name]

    def default_kind(self, role: str, spec: Mapping[str, Any]) -> str | None:
        """The kind a spec that names none of ``role`` uses: the role's default, or the one a
        registration of another role gives (the env suite's ``default_adapter``); None when
        neither does (or the other role's kind is unknown)."""
        record = self.role(role)
        if record.default_from is None:
            return record.default_kind
        other, option = record.default_from
        section = spec.get(self.role(other).spec_field)
        kind = section.get("kind") if isinstance(section, Mapping) else None
        reg = self._by_role[other].get(kind) if isinstance(kind, str) else None
        return reg.options.get(option) if reg is not None else None

    def names(self, role: str) -> list[str]:
        """Registered names of ``role``, in registration order."""
        return list(self._roles(role))

    def registrations(self, role: str | None = None) -> list[Registration]:
        """Registrations of ``role`` (all roles when None), in registration order."""
        roles = tuple(self._role) if role is None else (role,)
        return [reg for r in roles for reg in self._roles(r).values()]

    def get(self, role: str, name: str) -> Registration:
        """The registration of ``name`` in ``role``; :class:`RegistryError` with a suggestion."""
        entries = self._roles(role)
        if name not in entries:
            known = ", ".join(entries) or "none"
            skipped = [u for u in self.unavailable if u.role == role]
            note = ""
            if skipped:
                note = " Unavailable: " + "; ".join(f"{u.what} ({u.reason})" for u in skipped)
            raise RegistryError(
                f"unknown {role} kind {name!r}{did_you_mean(name, list(entries))} "
                f"(known: {known}).{note}"
            )
        return entries[name]

    def _roles(self, role: str) -> dict[str, Registration]:
        if role not in self._by_role:
            raise RegistryError(f"unknown role {role!r}{did_you_mean(role, list(self._role))} "
                                f"(roles: {', '.join(self._role)})")
        return self._by_role[role]

    # -- building --

    def build(self, role: str, config: Mapping[str, Any] | BaseModel, **extra: Any) -> Any:
        """Build a strategy from its spec: ``factory(**extra, **params)``; a factory registered
        by import path is imported here (after the parameters validated).

        ``config`` is a mapping with ``kind`` and the parameters (validated here), or a section
        of a validated spec (from :mod:`asa_plugin.spec.models`), whose fields are passed as they are,
        without validating them again. ``extra`` are the host-supplied arguments of the role
        (``context=`` for stop functions, ``suite=``/``seed=``/... for adapters). The role's
        nested-spec fields (:attr:`Role.nested`: the stop function's ``items`` of
        ``any_of``/``all_of``) are built first, recursively, with the same ``extra``, and
        passed to the factory as built strategies.
        """
        if isinstance(config, BaseModel):
            name = config.kind if "kind" in type(config).model_fields else None
            reg = self.get(role, name) if name is not None else None
            if reg is not None and (reg.params is None or isinstance(config, reg.params)):
                # a section of a validated spec: its fields are the parameters, as validated
                fields = reg.params.model_fields if reg.params is not None else {}
                kwargs = {key: getattr(config, key) for key in fields}
                return reg.factory(**extra, **self._built_nested(role, kwargs, extra))
            data = config.model_dump()
        else:
            data = dict(config)
        if "kind" not in data:
            raise RegistryError(
                f"{role} spec {data!r} has no 'kind'; you must name one of: "
                f"{', '.join(self.names(role)) or 'none'}"
            )
        name = data.pop("kind")
        reg = self.get(role, name)
        nested = self._built_nested(role, data, extra)
        kwargs = self._validate_params(reg, data)
        kwargs.update({key: nested[key] for key in self.role(role).nested if key in nested})
        return reg.factory(**extra, **kwargs)

    def _built_nested(self, role: str, values: dict[str, Any], extra: dict[str, Any]
                      ) -> dict[str, Any]:
        """``values`` with each nested-spec field of ``role`` that holds a list built, item by
        item, as strategies of the same role."""
        out = dict(values)
        for key in self.role(role).nested:
            if isinstance(out.get(key), list):
                out[key] = [self.build(role, item, **extra) for item in out[key]]
        return out

    @staticmethod
    def _validate_params(reg: Registration, data: dict[str, Any]) -> dict[str, Any]:
        if reg.params is None:
            if data:
                raise RegistryError(
                    f"{reg.role} {reg.name!r} takes no parameters, got: {', '.join(data)}"
                )
            return {}
        try:
            params = reg.params.model_validate(data)
        except ValidationError as exc:
            lines = [
                f"  {reg.role}.{'.'.join(str(p) for p in e['loc'])}: {e['msg']}"
                for e in exc.errors()
            ]
            raise RegistryError(
                f"invalid parameters for {reg.role} {reg.name!r}:\n" + "\n".join(lines)
            ) from None
        return {field: getattr(params, field) for field in type(params).model_fields}
