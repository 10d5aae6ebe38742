"""Integrate: giving the high level a head for the new skill. ``integrators`` grows the policy's
output layer by one row for the added skill, warm-started six ways (``start_obs_avg``,
``subpath_first``, ``random``, ...), and grows the optimizer's state with it;
``pseudo_rehearsal`` fits the new row from one of those warm starts so that the old behaviour
is kept at the batch's other states; ``params`` holds their parameters (pydantic only, read by
the registry without torch). The adapter calls the integrator from its ``add_skill``.
"""
