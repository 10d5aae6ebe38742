"""What went wrong in a run and whose it is: :class:`RunError` and :class:`BuildError` (a spec section a component could not be built from), and :func:`plugin_failure`, which blames a third-party plugin when the traceback ends in its code."""

from __future__ import annotations

from pathlib import Path

from asa_plugin.errors import AsaError
from asa_plugin.plugins.registry import PluginError
from asa_plugin.storage.files import (
    DamagedFileError,
)


def plugin_failure(exc: BaseException, where: str | None = None) -> PluginError | None:
    """A :class:`PluginError` naming the third-party plugin whose code raised ``exc`` (its
    distribution, the roles it registered and the function), or None when no frame of the
    traceback belongs to a plugin other than asa-plugin's own (with ``where``: always one)."""
    import traceback

    from asa_plugin.plugins.registry import (
        BUILTIN_DISTRIBUTION,
        get_plugin_manager,
        get_registry,
        plugin_distribution,
    )

    modules: dict[str, tuple[str, str, set[str]]] = {}  # module -> (plugin, source, roles)
    for reg in get_registry().registrations():
        if reg.distribution == BUILTIN_DISTRIBUTION:
            continue
        module = reg.module  # named without importing a factory registered by path
        entry = modules.setdefault(module, (reg.plugin, reg.source, set()))
        entry[2].add(f"{reg.role} {reg.name!r}")
    pm = get_plugin_manager()
    third_party = [(name, plugin) for name, plugin in pm.list_name_plugin()
                   if plugin_distribution(name)[0] != BUILTIN_DISTRIBUTION]
    for name, plugin in third_party:
        module = getattr(plugin, "__name__", None) or type(plugin).__module__
        if module:
            modules.setdefault(module, (name, f"plugin {name}", set()))
    objects = {id(plugin): name for name, plugin in third_party}
    culprit = None
    for frame, line in traceback.walk_tb(exc.__traceback__):
        owner = objects.get(id(frame.f_locals.get("self")))
        if owner is not None:  # a method of a plugin object: that plugin
            culprit = ((owner, f"plugin {owner}", set()), frame.f_code.co_filename, line,
                       frame.f_code.co_name)
            continue
        module = frame.f_globals.get("__name__", "")
        for prefix, entry in modules.items():
            if prefix and (module == prefix or module.startswith(prefix + ".")):
                culprit = (entry, frame.f_code.co_filename, line, frame.f_code.co_name)
    if culprit is None:
        if where is None:
            return None
        return PluginError(f"{where} failed: {type(exc).__name__}: {exc}")
    (plugin, source, roles), filename, line, function = culprit
    what = f" ({', '.join(sorted(roles))})" if roles else ""
    place = f" in {where}" if where else ""
    return PluginError(
        f"plugin {plugin!r} ({source}){what} raised {type(exc).__name__}: {exc}{place}, at "
        f"{filename}:{line} in {function}(); fix the plugin or leave its strategies out of the spec"
    )


def _damage(exc: BaseException, checkpoint: Path) -> str:
    """What is wrong with a checkpoint, naming the damaged file where the error tells it."""
    if isinstance(exc, DamagedFileError):
        return str(exc)
    name = exc.filename if isinstance(exc, OSError) else None
    text = f"{type(exc).__name__}: {exc}"
    return f"{name}: {text}" if name else f"{text} (a damaged file under {checkpoint})"


class RunError(AsaError, RuntimeError):
    """A run cannot start or continue; the message says why and what to do."""


class BuildError(RunError):
    """A component could not be built from its (valid-looking) spec section."""

    def __init__(self, section: str, message: str):
        self.section = section
        super().__init__(f"{section}: {message}")
