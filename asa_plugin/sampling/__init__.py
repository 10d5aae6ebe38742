"""Sampling: running the hierarchy, the sampler every adapter shares. ``skill_runner`` executes
skills in many env copies at once (a skill that can runs to its end in one call, the others are
ticked); ``sampler`` turns executions into high-level steps, episodes and the records the
detector reads, in lockstep (``HierarchySampler.step``) or without waiting (``collect``, with
the ``Rollout`` it returns); ``vec_env`` wraps it as an SB3 VecEnv for high levels trained by
SB3; ``numpy_policy`` evaluates SB3 MLP policies in numpy for the samplers.

``from asa_plugin.sampling import HierarchySampler, SkillRunner`` imports the module on first
access.
"""

from asa_plugin.lazy import lazy_exports

__all__ = ["HierarchySampler", "Rollout", "SkillRunner", "get_states"]

__getattr__, __dir__ = lazy_exports(__name__, {
    "HierarchySampler": "sampler", "SkillRunner": "skill_runner", "Rollout": "collect",
    "get_states": "skill_runner"
})
