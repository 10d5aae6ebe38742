"""Checking plugins against their contracts, in the spirit of gymnasium's ``env_checker``:
small checks, each testing one promise and raising
:class:`~asa_plugin.contracts.checking.ContractError` with a message that names the member and
what was expected. ``check_suite`` (``suite``) and ``check_adapter`` (``adapter``,
``repeatability``) check env suites and adapters; ``check_detector`` and
``check_decision_rule`` (``detection``), ``check_reward``, ``check_stop_function`` and
``check_skill_factory`` (``training``) and ``check_integrator`` (``integration``) the
strategies; ``command`` is ``asa check SPEC.yaml``, which runs every checker that applies to a
spec's components with tiny budgets. A check that cannot be made warns with a
``CheckWarning``; every checker takes ``record(check, status, detail)``, told how each check went.
The cheap checks ``asa run`` makes while it runs live below, in
:mod:`asa_plugin.contracts.checking`.

Typical use, while writing a plugin::

    from asa_plugin.checks import check_adapter, check_detector, check_suite
    check_suite(MySuite())
    check_detector(MyDetector(min_count=5))

The names are imported from their modules on first access.
"""

from asa_plugin.lazy import lazy_exports

_EXPORTS = {
    "check_suite": "suite", "check_adapter": "adapter", "check_detector": "detection",
    "check_decision_rule": "detection", "planted_batch": "detection",
    "check_integrator": "integration", "check_reward": "training",
    "check_stop_function": "training", "check_skill_factory": "training",
    "sample_batch": "training",
}
__all__ = ["check_adapter", "check_decision_rule", "check_detector", "check_integrator",
           "check_reward", "check_skill_factory", "check_stop_function", "check_suite",
           "planted_batch", "sample_batch"]
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
