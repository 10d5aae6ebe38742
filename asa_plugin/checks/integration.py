"""Checking an integrator against its contract (``check_integrator``): the head grown by one row, the old rows and the inputs unchanged, finite weights, a fit report the host can log."""

from __future__ import annotations

from typing import Any

import numpy as np

from asa_plugin.contracts.checking import Checks, ContractError, Record, calling, type_name
from asa_plugin.contracts.records import Candidate
from asa_plugin.run.logs import non_finite_entry

INTEGRATOR_CHECKS = ("grown head", "old rows unchanged", "inputs unchanged",
                     "optimizer state kept", "fit report")


def check_integrator(integrator: Any, n: int = 4, h: int = 5,
                     record: Record | None = None) -> None:
    """Every check of an :class:`~asa_plugin.contracts.protocols.Integrator`.

    Called on a ``torch.nn.Linear`` head of ``n`` units over ``h`` features (after one Adam
    step, so its optimizer has moments) with a candidate of skills ``(0, 1)``, its start
    features and pseudo features: it must return a finite float ``(n + 1, h)`` weight and ``(n + 1,)`` bias
    (:func:`asa_plugin.integration.integrators.check_grown_head`, what the host checks), rows ``0..n-1``
    bit for bit the old ones, without changing the tensors it was given; grown through
    :func:`~asa_plugin.integration.integrators.grow_linear_head` with the optimizer, the head's old rows
    keep their Adam moments and the new one starts at zero. An integrator with ``last_fit``
    (:class:`~asa_plugin.contracts.optional.ReportsFit`) must leave it a dict of names to finite
    numbers or None after the call, which the host writes to ``events.jsonl``.
    """
    import torch

    from asa_plugin.contracts.boundary import PluginOutputError
    from asa_plugin.contracts.optional import optional_member
    from asa_plugin.contracts.protocols import IntegrationContext
    from asa_plugin.integration.integrators import check_grown_head, grow_linear_head

    torch_rng = torch.Generator().manual_seed(0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        linear = torch.nn.Linear(h, n)
    optimizer = torch.optim.Adam(linear.parameters(), lr=1e-2)
    features = torch.randn(6, h, generator=torch_rng)
    others = torch.randn(20, h, generator=torch_rng)  # batch states where it did not start
    (linear(features) ** 2).sum().backward()
    optimizer.step()
    optimizer.zero_grad()
    rows = np.random.default_rng(0).normal(size=(3, 2)).astype(np.float32)
    candidate = Candidate(skills=(0, 1), count=3, null_count=1.0, f_score=3.0,
                          start_observations=rows, end_observations=rows + 1)

    def context() -> IntegrationContext:
        return IntegrationContext(candidate=candidate, start_features=features[:3].clone(),
                                  generator=torch.Generator().manual_seed(1),
                                  pseudo_features=others.clone())

    checks = Checks(record, INTEGRATOR_CHECKS, f"Integrator ({type_name(integrator)})")
    weight = linear.weight.detach().clone()
    bias = linear.bias.detach().clone()
    with checks.check("grown head"):
        if not callable(integrator):
            raise ContractError(f"Integrator: {type_name(integrator)} is not callable; it is "
                                "called as integrator(weight, bias, context)")
        given = (weight.clone(), bias.clone())
        with torch.no_grad():
            result = calling("Integrator.__call__", integrator, given[0], given[1], context())
        try:
            new_weight, new_bias = check_grown_head(integrator, result, linear)
        except PluginOutputError as exc:
            raise ContractError(f"Integrator.__call__: {exc}") from None
    with checks.check("old rows unchanged"):
        if not torch.equal(new_weight[:n].to(weight.dtype), weight) or \
                not torch.equal(new_bias[:n].to(bias.dtype), bias):
            row = next(i for i in range(n) if not torch.equal(new_weight[i], weight[i])
                       or not torch.equal(new_bias[i], bias[i]))
            raise ContractError(f"Integrator.__call__: returned row {row} changed (weight or "
                                "bias); rows 0..n-1 must come back bit for bit, so the old "
                                "skills keep their relative probabilities")
    with checks.check("inputs unchanged"):
        if not (torch.equal(given[0], weight) and torch.equal(given[1], bias)):
            raise ContractError("Integrator.__call__: changed the weight or bias tensors it was "
                                "given (in place); it must return new tensors")
    with checks.check("optimizer state kept"):
        old_moments = {name: {k: v.clone() for k, v in optimizer.state[p].items()}
                       for name, p in (("weight", linear.weight), ("bias", linear.bias))}
        try:
            grown = grow_linear_head(linear, integrator, context(), optimizer=optimizer)
        except PluginOutputError as exc:
            raise ContractError(f"Integrator.__call__: {exc}") from None
        for name, old in old_moments.items():
            param = getattr(grown, name)
            state = optimizer.state.get(param, {})
            for key, value in old.items():
                new = state.get(key)
                if not torch.is_tensor(value) or value.ndim == 0:
                    continue
                if new is None or not torch.equal(new[:n], value) or bool(new[n:].any()):
                    raise ContractError(
                        f"Integrator: growing the head with grow_linear_head(..., optimizer=) "
                        f"did not keep the Adam {key!r} of the {name} (old rows kept, the new "
                        "one zero)")
    fit = optional_member(integrator, "last_fit", "Integrator")
    if isinstance(fit, dict) and not fit:  # none, or an empty report: nothing to log
        checks.skip("fit report", "no last_fit (optional)", warn=False)
        return
    with checks.check("fit report"):
        check_fit_report(integrator, fit)


def check_fit_report(integrator: Any, fit: Any) -> None:
    """``last_fit`` as the host logs it: a dict of names to finite numbers or None."""
    where = f"Integrator ({type_name(integrator)}).last_fit"
    if not isinstance(fit, dict):
        raise ContractError(f"{where}: is a {type(fit).__name__}; it must be a dict of names to "
                            "numbers")
    for key, value in fit.items():
        if not isinstance(key, str):
            raise ContractError(f"{where}: key {key!r} is not a string")
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
            raise ContractError(f"{where}[{key!r}]: is a {type(value).__name__}; it must be a "
                                "number or None")
    found = non_finite_entry(fit)  # what the host's event writer would refuse
    if found:
        raise ContractError(f"{where}: {found}: JSON has no NaN or infinity, so the host cannot "
                            "log it; report None for a value that does not apply")
