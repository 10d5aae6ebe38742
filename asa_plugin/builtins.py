"""The core's strategies (detector, decision rules, rewards, stop functions, integrators, skill
factory), registered through the ``asa_plugin`` entry-point group like any third-party plugin
(``[project.entry-points.asa_plugin] core = "asa_plugin.builtins"``).

The bundled adapters and environments are plugins of their own (``asa_plugin.adapters.plugin``
and ``asa_plugin.envs.plugin``): the core imports nothing from them.

Every strategy is registered by import path (``"module:attr"``) with its parameter model from a
``*_params`` module that imports only pydantic, so loading this plugin (for ``asa validate``,
``asa schema``, ``asa plugins``) imports neither numpy nor torch nor SB3; a run imports each
strategy's module (numpy, or torch and SB3 for the integrators and the ``sb3`` skill factory)
when it builds it.
"""

from __future__ import annotations

from asa_plugin.detection.decision_params import FScoreJumpParams, ManualParams, ThresholdParams
from asa_plugin.detection.params import TrieDetectorParams
from asa_plugin.integration.params import INTEGRATOR_PARAMS, PseudoRehearsalParams
from asa_plugin.plugins.hookspecs import hookimpl
from asa_plugin.training.reward_params import HypercubeParams, L2ThresholdParams, ShapedParams
from asa_plugin.training.sb3_params import SB3SkillFactoryParams
from asa_plugin.training.stop_function_params import STOP_FUNCTION_PARAMS


@hookimpl
def asa_register_detectors(register):
    register("trie", "asa_plugin.detection.candidates:TrieDetector", params=TrieDetectorParams,
             description="subsequence trie; best f-score C/C_H over lengths min..max")


@hookimpl
def asa_register_decision_rules(register):
    register("f_score_jump", "asa_plugin.detection.decision:FScoreJumpRule", params=FScoreJumpParams,
             description="add a skill when the best f-score jumps by `factor` over the "
             "previous iteration")
    register("threshold", "asa_plugin.detection.decision:ThresholdRule", params=ThresholdParams,
             description="add a skill when the best f-score reaches `min_f_score`")
    register("manual", "asa_plugin.detection.decision:ManualRule", params=ManualParams,
             description="add the best candidate at the listed iterations")
    register("never", "asa_plugin.detection.decision:NeverRule", description="never add a skill (base run)")


@hookimpl
def asa_register_rewards(register):
    register("hypercube", "asa_plugin.training.rewards:HypercubeReward", params=HypercubeParams,
             description="1 when every dimension of phi(s) is within eps of phi(s_e) (the paper's)")
    register("l2_threshold", "asa_plugin.training.rewards:L2ThresholdReward", params=L2ThresholdParams,
             description="1 when ||s - s_e||_2 < eps on raw states (original ASA)")
    register("shaped", "asa_plugin.training.rewards:ShapedHypercubeReward", params=ShapedParams,
             description="hypercube reward plus potential-based shaping towards s_e")


_STOP_FUNCTION_DESCRIPTIONS = {
    "fixed_duration": "stop after exactly n primitive steps",
    "end_region": "stop in the hypercube of any end state, or after t_max steps (the paper's)",
    "random_duration": "stop after a duration drawn uniformly from [min, max]",
    "predicate": "stop when a named Python predicate (StopFunctionContext.predicates) says so",
    "any_of": "stop when any of the nested stop functions (items) stops",
    "all_of": "stop when all of the nested stop functions (items) stop",
}


@hookimpl
def asa_register_stop_functions(register):
    # The host calls factory(context=StopFunctionContext, **params) and builds nested any_of /
    # all_of items itself; the make_<kind> factories of stop_functions.py take exactly that call.
    for name, params in STOP_FUNCTION_PARAMS.items():
        register(name, f"asa_plugin.training.stop_functions:make_{name}", params=params,
                 description=_STOP_FUNCTION_DESCRIPTIONS.get(name, ""))


#: integrator kind -> its class in asa_plugin.integration.integrators (imported when a run builds it)
INTEGRATOR_CLASSES: dict[str, str] = {
    "random": "RandomIntegrator",
    "random_biased": "RandomBiasedIntegrator",
    "start_obs_avg": "StartObsAvgIntegrator",
    "subpath_avg": "SubpathAvgIntegrator",
    "subpath_smooth_avg": "SubpathSmoothAvgIntegrator",
    "subpath_first": "SubpathFirstIntegrator",
}

#: integrator kind -> description: the class docstring's first line, written out so listing
#: them needs no torch (tests/test_cli_imports.py checks that they still agree)
_INTEGRATOR_DESCRIPTIONS: dict[str, str] = {
    "random": "Fresh random row; bias = mean of the old biases (the new skill starts 'typical').",
    "random_biased": (
        "Fresh random row; bias = ``max(old biases) + bonus`` to encourage trying the new skill."
    ),
    "start_obs_avg": "Imitate what the policy did at the candidate's start states.",
    "subpath_avg": (
        "Mean of the rows (and biases) of the skills in the candidate sequence, with repetition."
    ),
    "subpath_smooth_avg": (
        "Weighted mean of the sequence's rows: position ``j`` has weight ``decay**j``."
    ),
    "subpath_first": (
        "Copy of the row and bias of the sequence's first skill (plus optional noise)."
    ),
}


@hookimpl
def asa_register_integrators(register):
    for name, cls in INTEGRATOR_CLASSES.items():
        register(name, f"asa_plugin.integration.integrators:{cls}", params=INTEGRATOR_PARAMS.get(name),
                 description=_INTEGRATOR_DESCRIPTIONS[name])
    register("pseudo_rehearsal",
             "asa_plugin.integration.pseudo_rehearsal:PseudoRehearsalIntegrator",
             params=PseudoRehearsalParams, description="Fit the new unit: old shares kept at "
             "batch states, prior share at the start states.")


@hookimpl
def asa_register_skill_factories(register):
    register("sb3", "asa_plugin.training.sb3:SB3SkillFactory", params=SB3SkillFactoryParams,
             description="train the new skill with stable-baselines3 TRPO/PPO")
