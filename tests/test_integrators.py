"""Tests of the integrators and of head / optimizer-state growth."""

import copy

import numpy as np
import pytest
import torch

from asa_plugin.contracts.protocols import IntegrationContext, Integrator
from asa_plugin.contracts.records import Candidate
from asa_plugin.integration.integrators import (
    INTEGRATOR_PARAMS,
    INTEGRATORS,
    RandomBiasedIntegrator,
    RandomIntegrator,
    StartObsAvgIntegrator,
    SubpathAvgIntegrator,
    SubpathFirstIntegrator,
    SubpathSmoothAvgIntegrator,
    grow_linear_head,
    grow_optimizer_state,
)

N_SKILLS, HIDDEN = 5, 8


def make_head(seed: int = 0) -> torch.nn.Linear:
    torch.manual_seed(seed)
    head = torch.nn.Linear(HIDDEN, N_SKILLS)
    with torch.no_grad():
        head.bias.normal_(0, 1.0)
    return head


def make_context(skills=(1, 2, 1), count: int = 12, seed: int = 0) -> IntegrationContext:
    candidate = Candidate(
        skills=tuple(skills), count=count, null_count=1.0, f_score=float(count),
        start_observations=np.zeros((count, 2)), end_observations=np.zeros((count, 2)),
    )
    gen = torch.Generator().manual_seed(seed)
    features = torch.randn(count, HIDDEN, generator=torch.Generator().manual_seed(seed + 1)) * 2
    return IntegrationContext(candidate=candidate, start_features=features, generator=gen)


@pytest.mark.parametrize("kind", sorted(INTEGRATORS))
def test_old_rows_unchanged_and_ratios_kept(kind):
    head = make_head()
    integrator = INTEGRATORS[kind]()
    assert isinstance(integrator, Integrator)
    weight, bias = integrator(head.weight, head.bias, make_context())
    assert weight.shape == (N_SKILLS + 1, HIDDEN) and bias.shape == (N_SKILLS + 1,)
    assert weight.dtype == head.weight.dtype and not weight.requires_grad
    assert torch.equal(weight[:N_SKILLS], head.weight) and torch.equal(bias[:N_SKILLS], head.bias)
    assert torch.isfinite(weight).all() and torch.isfinite(bias).all()
    features = torch.randn(50, HIDDEN, generator=torch.Generator().manual_seed(9))
    old = torch.softmax(features @ head.weight.T + head.bias, dim=1)
    new = torch.softmax(features @ weight.T + bias, dim=1)
    renormalised = new[:, :N_SKILLS] / new[:, :N_SKILLS].sum(dim=1, keepdim=True)
    torch.testing.assert_close(renormalised, old, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("kind", sorted(INTEGRATORS))
def test_same_seed_same_row(kind):
    head = make_head()
    a = INTEGRATORS[kind]()(head.weight, head.bias, make_context(seed=3))
    b = INTEGRATORS[kind]()(head.weight, head.bias, make_context(seed=3))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])


def test_random_integrators():
    head = make_head()
    w1, b1 = RandomIntegrator()(head.weight, head.bias, make_context(seed=1))
    w2, _ = RandomIntegrator()(head.weight, head.bias, make_context(seed=2))
    assert not torch.equal(w1[-1], w2[-1])
    assert w1[-1].abs().max() <= 1 / HIDDEN**0.5
    assert b1[-1].item() == pytest.approx(head.bias.mean().item(), abs=1e-6)
    wm, _ = RandomIntegrator(init="match")(head.weight, head.bias, make_context(seed=1))
    assert wm[-1].std().item() == pytest.approx(head.weight.std().item(), rel=0.8)
    _, bb = RandomBiasedIntegrator(bonus=2.0)(head.weight, head.bias, make_context())
    assert bb[-1].item() == pytest.approx(head.bias.max().item() + 2.0, abs=1e-6)
    with pytest.raises(ValueError, match="init"):
        RandomIntegrator(init="xavier")


def test_subpath_integrators_weights():
    head = make_head()
    W, b = head.weight.detach(), head.bias.detach()
    ctx = make_context(skills=(1, 2, 1))
    w, bias = SubpathAvgIntegrator()(head.weight, head.bias, ctx)
    torch.testing.assert_close(w[-1], (2 * W[1] + W[2]) / 3)
    torch.testing.assert_close(bias[-1], (2 * b[1] + b[2]) / 3)
    w, bias = SubpathSmoothAvgIntegrator(decay=0.5)(head.weight, head.bias, ctx)
    # positions weigh 1, 1/2, 1/4: skill 1 gets 1.25 / 1.75, skill 2 gets 0.5 / 1.75
    torch.testing.assert_close(w[-1], (1.25 * W[1] + 0.5 * W[2]) / 1.75)
    w, bias = SubpathSmoothAvgIntegrator(decay=1.0)(head.weight, head.bias, ctx)
    torch.testing.assert_close(w[-1], (2 * W[1] + W[2]) / 3)
    w, bias = SubpathFirstIntegrator()(head.weight, head.bias, make_context(skills=(3, 0)))
    assert torch.equal(w[-1], W[3]) and torch.equal(bias[-1], b[3])
    w, _ = SubpathFirstIntegrator(noise=0.01)(head.weight, head.bias, make_context(skills=(3, 0)))
    assert 0 < (w[-1] - W[3]).abs().max() < 0.1
    with pytest.raises(ValueError, match="outside the head"):
        SubpathAvgIntegrator()(head.weight, head.bias, make_context(skills=(1, 7)))


@pytest.mark.parametrize("seed", range(6))
def test_start_obs_avg_at_least_as_likely_as_the_average_old_skill(seed):
    head = make_head(seed)
    ctx = make_context(count=20, seed=seed)
    w, b = StartObsAvgIntegrator()(head.weight, head.bias, ctx)
    probs = torch.softmax(ctx.start_features @ w.T + b, dim=1)
    average_old = probs[:, :N_SKILLS].mean(dim=1)
    assert torch.all(probs[:, -1] >= average_old * (1 - 1e-6))
    # it imitates the policy: the new row leans to the skills preferred at the start states
    chosen = torch.softmax(ctx.start_features @ head.weight.T + head.bias, 1).mean(0)
    torch.testing.assert_close(w[-1], (chosen.double() @ head.weight.double()).float())


def test_start_obs_avg_single_state_needs_no_bias_lift():
    head = make_head(1)
    ctx = make_context(count=1)
    _, b = StartObsAvgIntegrator()(head.weight, head.bias, ctx)
    p = torch.softmax(ctx.start_features @ head.weight.T + head.bias, 1)[0]
    assert b[-1].item() == pytest.approx((p @ head.bias).item(), abs=1e-6)


def test_start_obs_avg_needs_features():
    head = make_head()
    ctx = make_context()
    ctx.start_features = None
    with pytest.raises(ValueError, match="start_features"):
        StartObsAvgIntegrator()(head.weight, head.bias, ctx)


def train(head, optimizer, steps, n_classes, seed=0):
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.randn(32, HIDDEN, generator=gen)
        y = torch.randint(0, n_classes, (32,), generator=gen)
        optimizer.zero_grad()
        torch.nn.functional.cross_entropy(head(x)[:, :n_classes], y).backward()
        optimizer.step()


def test_grow_linear_head_keeps_adam_moments_and_training_continues():
    head = make_head()
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    train(head, optimizer, 5, N_SKILLS)
    twin = copy.deepcopy(head)
    twin_optimizer = torch.optim.Adam(twin.parameters(), lr=1e-2)
    twin_optimizer.load_state_dict(copy.deepcopy(optimizer.state_dict()))
    old_state = {k: v.clone() for k, v in optimizer.state[head.weight].items()}

    grown = grow_linear_head(head, SubpathAvgIntegrator(), make_context(), optimizer)
    assert grown.out_features == N_SKILLS + 1
    params = optimizer.param_groups[0]["params"]
    assert params[0] is grown.weight and params[1] is grown.bias
    state = optimizer.state[grown.weight]
    assert torch.equal(state["exp_avg"][:N_SKILLS], old_state["exp_avg"])
    assert torch.equal(state["exp_avg_sq"][:N_SKILLS], old_state["exp_avg_sq"])
    assert torch.count_nonzero(state["exp_avg"][N_SKILLS:]) == 0
    assert torch.equal(state["step"], old_state["step"])
    assert head.weight not in optimizer.state

    # a loss on the old skills only: the grown head's old rows follow the old head exactly
    train(grown, optimizer, 3, N_SKILLS, seed=1)
    train(twin, twin_optimizer, 3, N_SKILLS, seed=1)
    torch.testing.assert_close(grown.weight[:N_SKILLS], twin.weight, rtol=0, atol=1e-6)
    torch.testing.assert_close(grown.bias[:N_SKILLS], twin.bias, rtol=0, atol=1e-6)
    # and a loss involving the new skill trains the new row
    before = grown.weight[-1].detach().clone()
    train(grown, optimizer, 2, N_SKILLS + 1, seed=2)
    assert not torch.equal(grown.weight[-1], before)


def test_grow_optimizer_state_columns_and_momentum():
    layer = torch.nn.Linear(3, 4, bias=False)
    optimizer = torch.optim.SGD(layer.parameters(), lr=0.1, momentum=0.9)
    layer(torch.ones(2, 3)).sum().backward()
    optimizer.step()
    buffer = optimizer.state[layer.weight]["momentum_buffer"].clone()
    wider = torch.nn.Parameter(torch.cat([layer.weight.detach(), torch.zeros(4, 2)], dim=1))
    grow_optimizer_state(optimizer, layer.weight, wider, rows_added=2, dim=1)
    grown_buffer = optimizer.state[wider]["momentum_buffer"]
    assert grown_buffer.shape == (4, 5)
    assert torch.equal(grown_buffer[:, :3], buffer)
    assert torch.count_nonzero(grown_buffer[:, 3:]) == 0
    with pytest.raises(ValueError, match="expected"):
        grow_optimizer_state(optimizer, wider, torch.nn.Parameter(torch.zeros(6, 5)))
    with pytest.raises(ValueError, match="not among"):
        grow_optimizer_state(optimizer, torch.nn.Parameter(torch.zeros(2, 2)),
                             torch.nn.Parameter(torch.zeros(3, 2)))


def test_grow_head_without_bias_or_optimizer():
    head = torch.nn.Linear(HIDDEN, N_SKILLS, bias=False)
    grown = grow_linear_head(head, SubpathFirstIntegrator(), make_context(skills=(2,)))
    assert grown.bias is None and torch.equal(grown.weight[-1], head.weight[2])


def test_params_models_build_every_integrator():
    assert set(INTEGRATOR_PARAMS) == set(INTEGRATORS)
    for kind, params in INTEGRATOR_PARAMS.items():
        values = {} if params is None else params().model_dump()
        assert isinstance(INTEGRATORS[kind](**values), Integrator)
