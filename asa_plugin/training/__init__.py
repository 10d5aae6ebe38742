"""Train: making the new skill for a chosen candidate. ``normalization`` fits the running
normaliser phi and picks the goal's dimensions; ``rewards`` are the skill-training rewards
(``hypercube``, ``l2_threshold``, ``shaped``) and ``stop_functions`` the new skill's stop
functions; ``skill_env`` is the environment the skill learns in (a gymnasium wrapper and an SB3
VecEnv over the suite's VectorEnv); ``sb3`` is the ``sb3`` skill factory (early stops,
``keep_best``) with ``demonstrations`` (``warm_start: replay``: the candidate's own skills
replayed and the policy fitted to them), ``algorithms`` (the SB3 algorithms a spec can name),
``trpo`` and ``trpo_fisher`` (TRPO with analytic Fisher-vector products) and ``threads`` (torch's
thread count around training). The ``*_params`` modules hold the strategies' parameters
(pydantic only, read by the registry without numpy or torch).
"""
