"""Plugins: how strategies, adapters and env suites come in. ``hookspecs`` declares one pluggy
hook per role (``asa_register_<role>s(register)``) and the lifecycle hooks; ``registry`` loads
every plugin of the ``asa_plugin`` entry-point group (the core's own strategies, registered by
:mod:`asa_plugin.builtins`, come first), records each registration with its plugin and
distribution, builds the strategies from validated parameters (importing a ``module:attr``
factory the first time it is built) and the discriminated unions the spec validates with.

``from asa_plugin.plugins import hookimpl, get_registry`` imports the module on first access.
"""

from asa_plugin.lazy import lazy_exports

__all__ = ["PluginError", "Registry", "RegistryError", "get_plugin_manager", "get_registry", "hookimpl", "reset_registry"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "hookimpl": "hookspecs", "Registry": "registry", "RegistryError": "registry",
    "PluginError": "registry", "get_registry": "registry", "get_plugin_manager": "registry",
    "reset_registry": "registry"
})
