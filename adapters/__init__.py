"""HRL agents that host ASA (installed as ``asa_plugin.adapters``).

* ``options``: state-terminated options agent, SB3 TRPO/PPO high level (``options.py``);
* ``option_critic``: fixed-duration option-critic in torch (``option_critic.py``);
* ``hippo``: HiPPO-like jointly trained latent skills (``hippo.py``).

They are registered through the ``asa_plugin`` entry-point group by ``plugin.py``, and sample
through the core's ``asa_plugin.sampling.sampler`` (the options and option-critic agents).
"""
