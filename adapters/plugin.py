"""The bundled HRL adapters, registered through the ``asa_plugin`` entry-point group exactly as
a third-party adapter would be (``[project.entry-points.asa_plugin] adapters = ...``)."""

from __future__ import annotations

from asa_plugin.adapters.hippo import HippoAdapter, HippoParams
from asa_plugin.adapters.option_critic import OptionCriticAdapter, OptionCriticParams
from asa_plugin.adapters.options import OptionsAdapter, OptionsAdapterParams
from asa_plugin.hookspecs import hookimpl


@hookimpl
def asa_register_adapters(register):
    register("options", OptionsAdapter, params=OptionsAdapterParams,
             description="state-terminated options agent, SB3 TRPO/PPO high level")
    register("option_critic", OptionCriticAdapter, params=OptionCriticParams,
             description="fixed-duration option-critic (torch)")
    register("hippo", HippoAdapter, params=HippoParams,
             description="HiPPO-like baseline with jointly trained latent skills")
