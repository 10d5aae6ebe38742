"""Experiment: grids of conditions x seeds behind ``asa experiment``. ``grid`` reads and checks
the experiment file; ``plan`` is the run plan both backends share (skipped, ordered and
dependent runs); ``job`` runs one condition x seed, the job of both backends; ``local_backend``
runs the plan in worker processes on this machine, ``ray_backend`` as Ray tasks (Ray imported
only there) with ``ray_reaper`` ending a local Ray instance's processes once its driver is gone;
``command`` is ``asa experiment`` itself (schedule, then aggregate); ``aggregate`` writes the
results (``aggregate.csv``, summaries, skill quality, plots) with ``statistics`` and
``report``.
"""
