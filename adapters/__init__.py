"""HRL agents that host ASA (installed as ``asa_plugin.adapters``).

* ``options``: state-terminated options agent, SB3 TRPO/PPO high level (``options.py``);
* ``option_critic``: fixed-duration option-critic in torch (``option_critic.py``);
* ``hippo``: HiPPO-like jointly trained latent skills (the package ``hippo/``).

They are registered through the ``asa_plugin`` entry-point group by ``plugin.py``, and take
what every adapter needs from ``asa_plugin.adapter_kit``; the options and option-critic agents
sample through the core's ``asa_plugin.sampling.sampler``, HiPPO through its own loop.
"""
