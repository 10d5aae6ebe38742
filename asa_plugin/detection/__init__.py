"""Detect: finding the missing skill. A skill sequence that recurs in the high level's
trajectories more often than a random policy would produce it is a candidate: ``trie`` counts
every sequence and its null count, ``candidates`` scores them by their f-score and ranks them
(``detect``, the ``trie`` detector), ``decision`` says when to add the best one (``f_score_jump``,
``threshold``, ``manual``, ``never``), ``trajectory_files`` reads logged trajectories for
``asa detect``; the ``*params`` modules hold the strategies' parameters (pydantic only, read by
the registry without numpy), ``param_checks`` the checks they share with ``asa detect``'s flags.

``from asa_plugin.detection import detect, load_trajectories_jsonl, sample_trajectories_path``
imports those modules on first access.
"""

from asa_plugin.lazy import lazy_exports

__all__ = ["TrieDetector", "detect", "detect_file", "load_batch_jsonl", "load_trajectories_jsonl",
           "sample_trajectories_path"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "TrieDetector": "candidates", "detect": "candidates", "detect_file": "candidates",
    "load_batch_jsonl": "trajectory_files", "load_trajectories_jsonl": "trajectory_files",
    "sample_trajectories_path": "trajectory_files"})
