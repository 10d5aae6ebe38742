"""The bundled HRL adapters, registered through the ``asa_plugin`` entry-point group exactly as
a third-party adapter would be (``[project.entry-points.asa_plugin] adapters = ...``).

Each adapter is registered by import path with its parameter model from a pydantic-only module
(``*_params.py``): listing the plugins or validating a spec imports no torch or SB3; a run
imports the adapter it builds.
"""

from __future__ import annotations

from asa_plugin.adapters.hippo.params import HippoParams
from asa_plugin.adapters.option_critic_params import OptionCriticParams
from asa_plugin.adapters.options_params import OptionsAdapterParams
from asa_plugin.plugins.hookspecs import hookimpl


@hookimpl
def asa_register_adapters(register):
    register("options", "asa_plugin.adapters.options:OptionsAdapter",
             params=OptionsAdapterParams,
             description="state-terminated options agent, SB3 TRPO/PPO high level")
    register("option_critic", "asa_plugin.adapters.option_critic:OptionCriticAdapter",
             params=OptionCriticParams, description="fixed-duration option-critic (torch)")
    register("hippo", "asa_plugin.adapters.hippo.adapter:HippoAdapter", params=HippoParams,
             description="HiPPO-like baseline with jointly trained latent skills")
