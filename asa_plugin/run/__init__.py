"""Run: the ASA loop behind ``asa run``. ``loop`` is the loop (``Run``: train an iteration,
detect, decide, add a skill, log, checkpoint) with its halves ``adding`` (a chosen candidate's
skill trained and integrated), ``saving`` (checkpoints and finite weights) and ``recording``
(events, metrics, TensorBoard, time); ``prepare`` parses ``--set``, loads the spec and starts or
resumes a run in its folder; ``checkpoints`` checks a checkpoint before a resume reads it
(integrity record, no pickle, unchanged spec) and ``convert`` rewrites an earlier one
(``asa convert-checkpoint --trust``); ``logs`` writes ``metrics.csv`` and ``events.jsonl`` and
restores them on resume; ``folder`` knows what a run writes, ``failures`` whose fault an error
is, ``provenance`` what code a run ran on, ``plotting`` the curves, ``summary`` what ``asa run``
prints at its end, ``progress`` the progress bars.
"""
