"""Tests of the ``pseudo_rehearsal`` integrator and of the pseudo features the adapter kit gives
it.

The head in these tests is peaked like a trained policy's (logits of std ~2.5 over 4 skills);
its features are ``tanh`` of Gaussian inputs (the batch) and a tight cluster in one corner (the
candidate's start states), so that the batch holds states far from the start states.
"""

import warnings

import numpy as np
import pytest
import torch

from asa_plugin.contracts.protocols import IntegrationContext, Integrator
from asa_plugin.contracts.records import Batch, Candidate, HighLevelStep, Trajectory
from asa_plugin.integration.integrators import StartObsAvgIntegrator, grow_linear_head
from asa_plugin.integration.pseudo_rehearsal import (
    PseudoRehearsalIntegrator,
    PseudoRehearsalParams,
)
from asa_plugin.plugins.registry import get_registry

N, H, STARTS = 4, 16, 30
#: how far (in feature space) a state is from the start states' mean to count as "far"
FAR = 3.0


def scene(seed: int = 0):
    """(head, batch features, start features, held-out far features) of one test scene."""
    gen = torch.Generator().manual_seed(seed)
    head = torch.nn.Linear(H, N)
    with torch.no_grad():
        head.weight.normal_(0, 1, generator=gen)
        head.bias.normal_(0, 1, generator=gen)
    centre = 2 * torch.randn(H, generator=gen)
    starts = torch.tanh(centre + 0.3 * torch.randn(STARTS, H, generator=gen))
    batch = torch.tanh(torch.randn(1000, H, generator=gen))
    held_out = torch.tanh(torch.randn(1000, H, generator=gen))
    far = held_out[(held_out - starts.mean(dim=0)).norm(dim=1) > FAR]
    assert len(far) > 900
    return head, batch, starts, far


def context(starts, pseudo, seed: int = 1) -> IntegrationContext:
    count = STARTS if starts is None else len(starts)
    candidate = Candidate(skills=(0, 1), count=count, null_count=1.0, f_score=30.0,
                          start_observations=np.zeros((count, 2)),
                          end_observations=np.zeros((count, 2)))
    return IntegrationContext(candidate=candidate, start_features=starts,
                              generator=torch.Generator().manual_seed(seed),
                              pseudo_features=pseudo)


def probabilities(weight, bias, features) -> torch.Tensor:
    with torch.no_grad():
        return torch.softmax(features @ weight.T + bias, dim=1)


@pytest.mark.parametrize("pseudo_inputs", ["batch", "gaussian"])
def test_old_behaviour_kept_far_from_the_starts_and_new_skill_preferred_at_them(pseudo_inputs):
    head, batch, starts, far = scene()
    integrator = PseudoRehearsalIntegrator(pseudo_inputs=pseudo_inputs)
    assert isinstance(integrator, Integrator)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # both targets met: no warning
        weight, bias = integrator(head.weight, head.bias, context(starts, batch))
    # the old rows and biases bit for bit
    assert torch.equal(weight[:N], head.weight) and torch.equal(bias[:N], head.bias)
    old, new = probabilities(head.weight, head.bias, far), probabilities(weight, bias, far)
    # renormalised over the old skills: kept exactly (the old rows are unchanged) ...
    torch.testing.assert_close(new[:, :N] / new[:, :N].sum(dim=1, keepdim=True), old,
                               rtol=1e-5, atol=1e-6)
    # ... and unrenormalised: |q_i - p_i| = q_new p_i, on held-out states far from the starts
    diff = (new[:, :N] - old).abs().max(dim=1).values
    assert float(diff.max()) < 0.05 and float(diff.mean()) < 0.003, (diff.max(), diff.mean())
    # the warm start alone moves them much more there
    w0, b0 = StartObsAvgIntegrator()(head.weight, head.bias, context(starts, batch))
    before = (probabilities(w0, b0, far)[:, :N] - old).abs().max(dim=1).values
    assert float(before.max()) > 0.2 and float(before.mean()) > 0.03
    # at the start states the new skill's share is raised to about prior_share = 0.5, above
    # the warm start's
    share = probabilities(weight, bias, starts)[:, N]
    warm = probabilities(w0, b0, starts)[:, N]
    assert abs(float(share.mean()) - 0.5) < 0.03, share.mean()
    assert float(share.mean()) > float(warm.mean()) + 0.1
    fit = integrator.last_fit
    assert fit["start_share_before"] == pytest.approx(float(warm.mean()), abs=1e-6)
    assert fit["start_share_after"] == pytest.approx(float(share.mean()), abs=1e-6)
    assert fit["far_share_after"] < 0.003 < fit["far_share_before"]


def test_a_warning_when_the_features_cannot_tell_the_starts_apart():
    head, batch, _, _ = scene()
    starts = batch[:STARTS].clone()  # start states like any other state of the batch
    with pytest.warns(UserWarning, match=r"do not tell the candidate's start states from the "
                                         r"batch's other states.*raise rehearsal_weight"):
        PseudoRehearsalIntegrator()(head.weight, head.bias, context(starts, batch[STARTS:]))


def test_prior_and_far_share_are_what_the_fit_aims_at():
    head, batch, starts, far = scene(seed=2)
    weight, bias = PseudoRehearsalIntegrator(prior_share=0.8, far_share=0.01)(
        head.weight, head.bias, context(starts, batch))
    assert abs(float(probabilities(weight, bias, starts)[:, N].mean()) - 0.8) < 0.03
    assert abs(float(probabilities(weight, bias, far)[:, N].mean()) - 0.01) < 0.005


def test_adam_reaches_what_lbfgs_does():
    head, batch, starts, _ = scene(seed=3)
    lbfgs = PseudoRehearsalIntegrator()
    adam = PseudoRehearsalIntegrator(optimizer="adam", epochs=300, learning_rate=0.05)
    for integrator in (lbfgs, adam):
        integrator(head.weight, head.bias, context(starts, batch))
    assert adam.last_fit["start_share_after"] == pytest.approx(
        lbfgs.last_fit["start_share_after"], abs=0.03)
    assert adam.last_fit["far_share_after"] < 0.005


def test_deterministic_under_the_generator():
    head, batch, starts, _ = scene(seed=4)
    integrator = PseudoRehearsalIntegrator(pseudo_items=200)
    a = integrator(head.weight, head.bias, context(starts, batch, seed=5))
    b = integrator(head.weight, head.bias, context(starts, batch, seed=5))
    c = integrator(head.weight, head.bias, context(starts, batch, seed=6))
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    assert not torch.equal(a[0], c[0])  # another sample of 200 of the 1000 batch states
    g = PseudoRehearsalIntegrator(pseudo_inputs="gaussian", pseudo_items=200)
    assert torch.equal(g(head.weight, head.bias, context(starts, batch, seed=5))[0],
                       g(head.weight, head.bias, context(starts, batch, seed=5))[0])


def test_missing_pseudo_features_is_one_clear_error():
    head, _, starts, _ = scene()
    with pytest.raises(ValueError, match=r"pseudo_rehearsal needs context\.pseudo_features.*"
                                         r"grow_head\(\.\.\., pseudo_features=\.\.\.\)"):
        PseudoRehearsalIntegrator()(head.weight, head.bias, context(starts, None))
    with pytest.raises(ValueError, match=r"context\.start_features"):
        PseudoRehearsalIntegrator()(head.weight, head.bias, context(None, starts))
    with pytest.raises(ValueError, match=r"pseudo_features must have shape \(count >= 1, 16\)"):
        PseudoRehearsalIntegrator()(head.weight, head.bias, context(starts, torch.zeros(3, 5)))


def test_grown_head_and_optimizer_state():
    head, batch, starts, _ = scene()
    optimizer = torch.optim.Adam(head.parameters(), lr=1e-2)
    (head(batch[:8]) ** 2).sum().backward()
    optimizer.step()
    moments = {name: optimizer.state[p]["exp_avg"].clone()
               for name, p in (("weight", head.weight), ("bias", head.bias))}
    grown = grow_linear_head(head, PseudoRehearsalIntegrator(), context(starts, batch),
                             optimizer=optimizer)
    assert grown.out_features == N + 1 and grown.weight.requires_grad
    assert torch.equal(grown.weight[:N], head.weight) and torch.equal(grown.bias[:N], head.bias)
    for name, old in moments.items():
        state = optimizer.state[getattr(grown, name)]["exp_avg"]
        assert torch.equal(state[:N], old) and not state[N:].any()
    assert any(p is grown.weight for p in optimizer.param_groups[0]["params"])


def test_registered_with_its_params_and_the_class_docstring():
    reg = get_registry().get("integrator", "pseudo_rehearsal")
    assert reg.params is PseudoRehearsalParams and reg.factory is PseudoRehearsalIntegrator
    assert reg.description == PseudoRehearsalIntegrator.__doc__.strip().splitlines()[0]
    built = reg.factory(**PseudoRehearsalParams(pseudo_inputs="gaussian").model_dump())
    assert built.params.pseudo_inputs == "gaussian" and built.params.prior_share == 0.5
    with pytest.raises(ValueError, match="prior_share"):
        PseudoRehearsalIntegrator(prior_share=1.0)


def test_adapter_kit_pseudo_features_leave_out_the_start_states():
    from asa_plugin.adapter_kit import pseudo_features_of

    rng = np.random.default_rng(0)
    obs = rng.normal(size=(41, 3)).astype(np.float32)
    steps = [HighLevelStep(skill=i % 2, start_obs=obs[i], end_obs=obs[i + 1]) for i in range(40)]
    batch = Batch([Trajectory(steps[:25]), Trajectory(steps[25:])], n_skills=2)
    starts = obs[[3, 7, 30]]
    candidate = Candidate(skills=(0, 1), count=3, null_count=1.0, f_score=3.0,
                          start_observations=starts.astype(np.float64),
                          end_observations=obs[[4, 8, 31]])
    got = pseudo_features_of(batch, candidate, lambda o: o * 2, seed=0)
    keep = [i for i in range(40) if i not in (3, 7, 30)]
    np.testing.assert_array_equal(got, obs[keep] * 2)
    few = pseudo_features_of(batch, candidate, lambda o: o, seed=1, limit=10)
    assert few.shape == (10, 3) and not np.isin(few[:, 0], starts[:, 0]).any()
    np.testing.assert_array_equal(few, pseudo_features_of(batch, candidate, lambda o: o,
                                                          seed=1, limit=10))
    assert pseudo_features_of(Batch([], n_skills=2), candidate, lambda o: o, seed=0) is None


def saturated_scene(seed: int = 0):
    """(head, batch features, start features): the start states differ from the batch's only
    along a saturated unit, by 5e-4 (the pathology Coin-gatherer's trained heads showed)."""
    gen = torch.Generator().manual_seed(seed)
    head = torch.nn.Linear(H, N)
    with torch.no_grad():
        head.weight.normal_(0, 1, generator=gen)
        head.bias.normal_(0, 1, generator=gen)
    batch = torch.tanh(torch.randn(1000, H, generator=gen))
    starts = torch.tanh(torch.randn(STARTS, H, generator=gen))
    batch[:, 0] = 0.999 + 1e-5 * torch.randn(1000, generator=gen)
    starts[:, 0] = 0.9995 + 1e-5 * torch.randn(STARTS, generator=gen)
    return head, batch, starts


def test_the_new_row_is_no_steeper_than_the_steepest_old_one():
    head, batch, starts = saturated_scene()
    steepest = float(head.weight.norm(dim=1).max())
    # unbounded, the fit meets both targets through the saturated unit with a huge weight
    free = PseudoRehearsalIntegrator(max_row_norm=None)
    weight, _ = free(head.weight, head.bias, context(starts, batch))
    assert float(weight[N].detach().norm()) > 100 * steepest
    assert free.last_fit["start_share_after"] == pytest.approx(0.5, abs=0.01)
    # the default bound: at most the steepest old row's norm (to 1%), the old rows untouched,
    # and the warning says the targets are not met at that scale
    bounded = PseudoRehearsalIntegrator()
    with pytest.warns(UserWarning, match="do not tell the candidate's start states"):
        weight, bias = bounded(head.weight, head.bias, context(starts, batch))
    assert 0.99 * steepest <= float(weight[N].detach().norm()) <= steepest
    assert torch.equal(weight[:N], head.weight) and torch.equal(bias[:N], head.bias)
    fit = bounded.last_fit
    assert fit["row_bound"] == pytest.approx(steepest) and fit["alpha"] > 0
    assert fit["row_norm"] == pytest.approx(float(weight[N].detach().norm()))
    # ... still more of the new skill at the start states than elsewhere
    assert fit["start_share_after"] > fit["far_share_after"]
    # a number as the bound; the warning names it, since it is what holds the fit back
    with pytest.warns(UserWarning, match=r"held at its bound 20, max_row_norm 20\.0"):
        weight, _ = PseudoRehearsalIntegrator(max_row_norm=20.0)(
            head.weight, head.bias, context(starts, batch))
    assert 19.8 <= float(weight[N].detach().norm()) <= 20.0


def test_a_bound_the_fit_already_meets_changes_nothing():
    head, batch, starts, _ = scene(seed=5)
    a = PseudoRehearsalIntegrator()
    b = PseudoRehearsalIntegrator(max_row_norm=None)
    wa, ba = a(head.weight, head.bias, context(starts, batch))
    wb, bb = b(head.weight, head.bias, context(starts, batch))
    assert a.last_fit["alpha"] == 0.0 and a.last_fit["row_norm"] <= a.last_fit["row_bound"]
    assert torch.equal(wa, wb) and torch.equal(ba, bb)


@pytest.mark.parametrize("value", [0, -1.0, "new"])
def test_a_bad_max_row_norm_is_refused(value):
    with pytest.raises(ValueError, match="max_row_norm"):
        PseudoRehearsalParams(max_row_norm=value)


@pytest.mark.slow  # one tiny Coin-gatherer run, ~5 s
def test_a_run_logs_the_fit_with_the_skill_added_event(tmp_path):
    from test_adoption import events_of, run_tiny

    status, _ = run_tiny(tmp_path, "integrator={kind: pseudo_rehearsal}")
    assert status == 0
    added = [e for e in events_of(tmp_path) if e["event"] == "skill_added"]
    assert len(added) == 1
    fit = added[0]["integration"]
    assert set(fit) >= {"start_share_before", "start_share_after", "far_share_after",
                        "row_norm", "row_bound", "alpha"}
    assert 0 < fit["row_norm"] <= fit["row_bound"] * (1 + 1e-9)
    # unbounded: no bound to log (None, not an infinity JSON cannot hold), and the run goes on
    status, _ = run_tiny(tmp_path / "unbounded",
                         "integrator={kind: pseudo_rehearsal, max_row_norm: null}")
    assert status == 0
    added = [e for e in events_of(tmp_path / "unbounded") if e["event"] == "skill_added"]
    assert len(added) == 1
    assert added[0]["integration"]["row_bound"] is None
    assert added[0]["integration"]["alpha"] == 0.0
    # an integrator that reports nothing adds no field
    status, _ = run_tiny(tmp_path / "plain")
    assert status == 0
    assert not any("integration" in e for e in events_of(tmp_path / "plain")
                   if e["event"] == "skill_added")
