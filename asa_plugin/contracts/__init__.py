"""Contracts: what the parts of an ASA system promise each other, read these first. ``records``
holds the data that crosses the boundaries (``HighLevelStep``, ``Trajectory``, ``Batch``,
``Candidate``); ``protocols`` the contracts of every role (``Detector``, ``DecisionRule``,
``SkillReward``, ``StopFunction``, ``SkillFactory``, ``Integrator``, ``HRLAdapter``, ``EnvSuite``,
``VectorEnv``, ``Skill``), the contexts the host passes and the optional members with their
defaults; ``boundary`` checks envs' and plugins' output where it enters the host (finite
observations, rewards, weights); ``checking`` the members and iterations ``asa run`` checks while
it runs, and what every checker reports with (``ContractError``, ``Checks``). The conformance
kit that exercises whole plugins is :mod:`asa_plugin.checks`, higher up.
"""
