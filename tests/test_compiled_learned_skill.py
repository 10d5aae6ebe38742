"""A learned skill run to its end in one compiled call on Coin-gatherer gives the transitions of
ticking it (``LearnedSkill.run`` -> ``CoinGathererVectorEnv.run_mlp_skill``).

Rounding: the ticked path evaluates the actor with numpy's float32 matrix product, the kernel
with float32 sums in its own order and its own (correctly rounded) tanh, so the logits of the
two paths agree to float32 rounding, not bit for bit (neither does numpy with itself: a row's
logits change in the last bits with the number of rows multiplied at once). An action can only
differ where the two largest logits are that close. The tests compare the paths exactly and
check, for every policy input the ticked path saw, that its two largest logits are further
apart than twice the difference between the two paths' logits for it
(:func:`assert_clear_of_ties`): the argmax cannot have been swapped by rounding, so a failed
comparison is a real difference, and an input that came that near a tie is named as such."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_compiled_matches_ticked
from gymnasium import spaces
from numba import njit
from stable_baselines3.common.policies import ActorCriticPolicy
from test_skill_env import GridWalkerBatch
from test_skill_training import TINY, CountingStop

from asa_plugin.contracts.protocols import SkillTrainingContext
from asa_plugin.contracts.records import Candidate
from asa_plugin.envs import coin_gatherer as cg
from asa_plugin.envs.coin_gatherer import OBS_SIZE, CoinGathererVectorEnv, load_map
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.sampling.numpy_policy import numpy_forward, pack_layers
from asa_plugin.sampling.skill_runner import SkillRunner
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.sb3 import LearnedSkill, SB3SkillFactory
from asa_plugin.training.skill_env import normalized_space, policy_observations, time_feature_space
from asa_plugin.training.stop_functions import EndRegion, FixedDuration

CAP = 60
T_MAX = 40
HORIZON = 50  # the time feature's horizon
FLAGS = np.arange(2, OBS_SIZE)  # holding and the six picked flags


def random_states(n: int, rng: np.random.Generator, last_coin: bool = False) -> np.ndarray:
    """``n`` valid states on distinct random free tiles with random flags (``last_coin``: five
    coins delivered and the sixth held)."""
    game_map = load_map()
    cells = rng.choice(game_map.free_cells(), size=n, replace=False)
    states = np.zeros((n, cg.STATE_SIZE), dtype=np.int64)
    states[:, 0], states[:, 1] = np.divmod(cells, game_map.cols)
    if last_coin:
        states[:, 2:-1] = 1
    else:
        picked = rng.random((n, cg.N_COINS)) < 0.5
        holding = (rng.random(n) < 0.5) & picked.any(axis=1)
        states[:, 3:-1] = picked
        states[:, 2] = holding | picked.all(axis=1)  # all six picked: one is still held
    states[:, -1] = states[:, 3:-1].sum(axis=1) - states[:, 2]
    return states


def env_at(states: np.ndarray) -> CoinGathererVectorEnv:
    env = CoinGathererVectorEnv(len(states), seed=0)
    for i, state in enumerate(states):
        env.set_state(i, state)
    return env


def start_normalizer(seed: int = 0) -> RunningNormalizer:
    """phi fitted on random walks from the start region: the flags never change there, so
    they are constant dimensions the end region must match exactly."""
    env = CoinGathererVectorEnv(32, seed=seed)
    rng = np.random.default_rng(seed)
    seen = [env.observations()] + [env.step(rng.integers(4, size=32))[0] for _ in range(40)]
    return RunningNormalizer.fit(np.concatenate(seen))


def random_policy(time_feature: bool, seed: int = 0) -> ActorCriticPolicy:
    """A 64x64 SB3 policy at its initialisation, every parameter then moved by noise (so the
    biases are not zero and the logits spread as after training)."""
    space = normalized_space(CoinGathererVectorEnv(1).observation_space)
    if time_feature:
        space = time_feature_space(space)
    torch.manual_seed(seed)
    policy = ActorCriticPolicy(space, spaces.Discrete(4), lambda _: 3e-4, net_arch=[64, 64])
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    return policy


def coin_skill(variant: str, states: np.ndarray, t_max: int = T_MAX, seed: int = 0) -> LearnedSkill:
    """A learned skill with an end-region stop whose end observations lie on its own paths:
    step 8 of every third start state, so many executions reach an end region on the way."""
    normalizer = start_normalizer(seed)
    if variant == "goal_dims":
        normalizer = normalizer.ignoring(np.isin(np.arange(OBS_SIZE), FLAGS))
    time_horizon = HORIZON if variant == "time_feature" else None
    policy = random_policy(time_horizon is not None, seed)
    walker = LearnedSkill(policy, normalizer, FixedDuration(8), time_horizon=time_horizon)
    env = env_at(states)
    runner = SkillRunner(env, [walker], CAP, seed=0, compiled=False)
    runner.set_observations(np.arange(len(states)), env.observations())
    runner.begin(np.arange(len(states)), np.zeros(len(states), dtype=np.int64))
    runner.run_until_stopped()
    ends = env.observations()[::3]
    stop = EndRegion(ends, normalizer, eps=0.1, t_max=t_max)
    return LearnedSkill(policy, normalizer, stop, time_horizon=time_horizon)


def run_both(skill: LearnedSkill, states: np.ndarray, cap: int = CAP):
    """Execute ``skill`` once from every state through a SkillRunner, compiled and ticked.

    Returns per path ``(steps, rewards, terminated, end states, actions per slot, ticks)``;
    the ticked path's actions come from its tick records, the compiled path's from
    ``run_mlp_skill(actions_out=...)`` on a fresh copy of the same start states (the runner's
    compiled call itself does not report actions). Also returns the ticked path's inputs.
    """
    n = len(states)
    slots = np.arange(n)
    out = {}
    inputs = []
    for compiled in (True, False):
        env = env_at(states)
        runner = SkillRunner(env, [skill], cap, seed=0, compiled=compiled)
        runner.set_observations(slots, env.observations())
        actions = [[] for _ in range(n)]

        def record(live, observations, steps, low, actions=actions, compiled=compiled):
            for i, a in zip(live.tolist(), low.tolist()):
                actions[i].append(a)
            if not compiled:
                inputs.append(policy_observations(skill.normalizer, observations, True, steps,
                                                  skill.time_horizon).astype(np.float32))

        runner.begin(slots, np.zeros(n, dtype=np.int64))
        runner.run_until_stopped(record)
        done, steps, rewards, terminated = runner.pop_finished()
        assert np.array_equal(done, slots)
        if compiled:
            buffer = np.full((n, cap), -1, dtype=np.int64)
            again = env_at(states).run_mlp_skill(slots, cap, **skill.mlp_run_arguments(),
                                                 actions_out=buffer)
            assert all(np.array_equal(x, y) for x, y in zip(again, (steps, rewards, terminated)))
            actions = [buffer[i, : steps[i]].tolist() for i in range(n)]
        out[compiled] = (steps, rewards, terminated, np.stack(env.get_states(slots)), actions,
                         runner.ticks)
    return out[True], out[False], inputs


def assert_clear_of_ties(skill: LearnedSkill, batches: list[np.ndarray]) -> None:
    """Every input the ticked path saw (``batches``: its inputs tick by tick) has its two
    largest logits, as the ticked path computed them, further apart than twice the largest
    difference between its logits there and in the kernel; then no rounding can have swapped
    the argmax, and the exact comparison of the transitions tests the kernel, not luck. Also
    checks that the differences are float32 rounding, not equality by accident."""
    numpy_logits = np.concatenate([numpy_forward(skill._actor, batch) for batch in batches])
    inputs = np.ascontiguousarray(np.concatenate(batches), dtype=np.float32)
    compiled = cg._mlp_rows(*pack_layers(skill._actor), inputs)
    difference = np.abs(compiled - numpy_logits).max(axis=1)
    top = np.sort(numpy_logits, axis=1)
    gap = top[:, -1] - top[:, -2]
    assert 0 < difference.max() < 1e-5 * np.abs(numpy_logits).max()  # rounding, not equality
    closest = int(np.argmin(gap / np.maximum(difference, 1e-30)))
    assert np.all(gap > 2 * difference), (
        f"an input within float32 rounding of a tie: logit gap {gap[closest]:.2e}, the paths' "
        f"logits differ by {difference[closest]:.2e}; its action may differ between the paths")


@pytest.mark.parametrize("variant, t_max", [("plain", T_MAX), ("time_feature", T_MAX),
                                            ("goal_dims", T_MAX), ("plain", 500)],
                         ids=["plain", "time_feature", "goal_dims", "cap_before_t_max"])
def test_compiled_run_gives_the_ticked_transitions(variant, t_max):
    states = random_states(300, np.random.default_rng(1))
    skill = coin_skill(variant, states, t_max=t_max)
    assert skill.mlp_run_arguments() is not None
    fast, slow, inputs = run_both(skill, states)
    for name, a, b in zip(("steps", "rewards", "terminated", "states"), fast[:4], slow[:4]):
        np.testing.assert_array_equal(a, b, err_msg=name)
    assert fast[4] == slow[4]  # the actions, slot by slot
    assert fast[5] == 0 < slow[5]  # the compiled path never ticked
    assert_clear_of_ties(skill, inputs)
    steps, _, terminated = slow[:3]
    limit = min(t_max, CAP)
    assert (steps == limit).any() and ((steps < limit) & ~terminated).sum() > 30  # both stops
    assert 0 < (steps < limit).mean() < 1
    if variant == "goal_dims":  # the flags neither reach the policy nor bound the end region
        assert np.all(skill.mlp_run_arguments()["input_scale"][FLAGS] == np.inf)


def test_deliveries_and_termination_inside_a_compiled_run():
    """From every one of 600 tiles with the last coin held: delivering it ends the episode
    mid-execution with reward 1, the same in both paths."""
    states = random_states(600, np.random.default_rng(2), last_coin=True)
    skill = coin_skill("time_feature", random_states(300, np.random.default_rng(1)))
    fast, slow, inputs = run_both(skill, states)
    for a, b in zip(fast[:4], slow[:4]):
        np.testing.assert_array_equal(a, b)
    assert fast[4] == slow[4]
    assert_clear_of_ties(skill, inputs)
    rewards, terminated = slow[1:3]
    assert terminated.sum() >= 5 and np.all(rewards[terminated] == 1.0)
    assert np.all(slow[3][terminated, -1] == cg.N_COINS)


def test_hierarchy_with_a_learned_skill_records_the_same_steps_compiled_and_ticked():
    """In the lockstep sampler next to the suite's skills, with episode ends and resets."""
    suite = CoinGathererSuite()
    states = random_states(300, np.random.default_rng(1))
    skill = coin_skill("time_feature", states)
    learned = len(suite.skills())  # the index the learned skill takes, after the suite's

    def choose(venv, rng):
        return np.where(rng.random(24) < 0.5, learned, rng.integers(learned, size=24))

    records = assert_compiled_matches_ticked(suite, lambda: [skill], choose, 15)
    assert sum(r[0] == learned for r in records) > 100


def test_a_skill_trained_by_the_factory_runs_compiled_unless_compiled_run_is_off():
    """Two TRPO iterations of the sb3 factory on Coin-gatherer (time feature, end-region stop);
    ``compiled_run: false`` gives a skill that is always ticked, and pickling keeps the choice
    (a skill pickled before the option existed loads ticked, as it ran)."""
    import pickle

    states = random_states(64, np.random.default_rng(8))
    normalizer = start_normalizer()
    env = env_at(states)
    rng = np.random.default_rng(9)
    for _ in range(6):
        env.step(rng.integers(4, size=len(states)))
    ends = env.observations().astype(np.float64)
    candidate = Candidate(skills=(1, 2), count=len(states), null_count=1.0,
                          f_score=float(len(states)), start_observations=env_at(states).observations(),
                          end_observations=ends, start_states=list(states),
                          end_states=[None] * len(states))
    skills = {}
    for compiled_run in (True, False):
        context = SkillTrainingContext(
            make_vector_env=lambda n, s: CoinGathererVectorEnv(n, seed=s),
            reward=HypercubeReward(0.1), normalizer=normalizer,
            stop_function=EndRegion(ends, normalizer, eps=0.1, t_max=T_MAX), seed=3,
            name="asa_coin")
        factory = SB3SkillFactory(iterations=2, time_feature=True, compiled_run=compiled_run,
                                  **{**TINY, "net_arch": [64, 64]})
        skills[compiled_run] = factory(candidate, context).skill
    trained, ticked_only = skills[True], skills[False]
    assert trained.compiled_run and not ticked_only.compiled_run
    fast, slow, inputs = run_both(trained, states)
    for a, b in zip(fast[:4], slow[:4]):
        np.testing.assert_array_equal(a, b)
    assert fast[4] == slow[4] and fast[5] == 0 < slow[5]
    assert_clear_of_ties(trained, inputs)
    assert ticked_only.run(env_at(states), np.arange(len(states)), CAP) is None
    assert ticked_only.mlp_run_arguments() is not None  # it could, but is told not to
    assert not pickle.loads(pickle.dumps(ticked_only)).compiled_run
    assert pickle.loads(pickle.dumps(trained)).compiled_run
    old = trained.state_dict()
    del old["compiled_run"]
    assert not LearnedSkill.from_state_dict(old, trained.stop_function).compiled_run


class ShiftedStop(EndRegion):
    """An end region whose test a subclass changed: only the ticked path knows it."""

    def should_stop(self, observations, steps, slots):
        return np.asarray(steps) >= 2


class ScaledNormalizer(RunningNormalizer):
    """A phi that is not RunningNormalizer's own."""

    def normalize(self, x):
        return 2.0 * super().normalize(x)


def test_skills_the_kernel_cannot_reproduce_keep_the_ticked_path():
    states = random_states(20, np.random.default_rng(5))
    base = coin_skill("plain", states)
    stop, normalizer, policy = base.stop_function, base.normalizer, base.policy
    scaled = ScaledNormalizer()
    scaled.load_state_dict(normalizer.state_dict())
    shifted = ShiftedStop(stop.end_observations, normalizer, stop.eps, stop.t_max)
    cases = {
        "sampling": LearnedSkill(policy, normalizer, stop, deterministic=False),
        "fixed duration stop": LearnedSkill(policy, normalizer, FixedDuration(5)),
        "counting stop": LearnedSkill(policy, normalizer, CountingStop()),
        "changed end region": LearnedSkill(policy, normalizer, shifted),
        "another phi": LearnedSkill(policy, scaled, stop),
    }
    env = env_at(states)
    slots = np.arange(len(states))
    for name, skill in cases.items():
        assert skill.mlp_run_arguments() is None, name
        assert skill.run(env, slots, CAP) is None, name
    assert base.run(GridWalkerBatch(4), np.arange(4), CAP) is None  # no run_mlp_skill there
    # the changed end region's own rule holds in the sampler: every execution takes 2 steps
    runner = SkillRunner(env, [cases["changed end region"]], CAP, seed=0)
    runner.set_observations(slots, env.observations())
    runner.begin(slots, np.zeros(len(slots), dtype=np.int64))
    runner.run_until_stopped()
    assert np.all(runner.pop_finished()[1] == 2) and runner.ticks == 2


def test_run_mlp_skill_names_what_is_wrong_with_its_arguments():
    states = random_states(4, np.random.default_rng(6))
    skill = coin_skill("plain", random_states(30, np.random.default_rng(1)))
    arguments = skill.mlp_run_arguments()
    env = env_at(states)
    slots = np.arange(4)
    before = np.stack(env.get_states(slots))
    with pytest.raises(ValueError, match="time feature"):  # a plain actor, told to add time
        env.run_mlp_skill(slots, CAP, **{**arguments, "time_horizon": 10})
    with pytest.raises(ValueError, match="input_mean"):
        env.run_mlp_skill(slots, CAP, **{**arguments, "input_mean": np.zeros(3)})
    with pytest.raises(ValueError, match="actions_out"):
        env.run_mlp_skill(slots, CAP, **arguments, actions_out=np.zeros((4, 5), dtype=np.int64))
    weights, biases, sizes, activations = arguments["layers"]
    with pytest.raises(ValueError, match="pack_layers"):
        env.run_mlp_skill(slots, CAP, **{**arguments,
                                         "layers": (weights[:-1], biases, sizes, activations)})
    assert np.array_equal(np.stack(env.get_states(slots)), before)  # refused before any step


def test_pack_layers_lays_the_actor_out_flat_and_the_float64_copy_is_exact():
    skill = coin_skill("time_feature", random_states(30, np.random.default_rng(1)))
    packed = pack_layers(skill._actor)
    assert packed.sizes.tolist() == [OBS_SIZE + 1, 64, 64, 4]
    assert packed.activations.tolist() == [1, 1, 0]
    offset = 0
    for (weight, bias, _), n_in, n_out in zip(skill._actor, packed.sizes[:-1], packed.sizes[1:]):
        block = packed.weights[offset : offset + n_in * n_out].reshape(n_in, n_out)
        assert np.array_equal(block, weight)
        offset += n_in * n_out
    assert offset == packed.weights.size and packed.weights.dtype == np.float32
    assert np.array_equal(pack_layers(skill._actor, np.float64).weights, packed.weights)
    with pytest.raises(ValueError, match="activation"):
        pack_layers([(skill._actor[0][0], skill._actor[0][1], "gelu")])
    with pytest.raises(ValueError, match="input must be"):
        pack_layers([skill._actor[0], skill._actor[0]])


def test_kernel_tanh_is_the_correctly_rounded_float32_tanh():
    @njit
    def kernel_tanh(x, out):
        for i in range(x.shape[0]):
            out[i] = cg._tanh(x[i])

    rng = np.random.default_rng(7)
    x = np.concatenate([rng.normal(size=200_000) * s for s in (1e-5, 1e-3, 0.1, 1.0, 4.0, 30.0)]
                       + [np.array([0.0, -0.0, 1e-3, -1e-3, 20.0, -20.0, 1e300, -1e300])])
    got = np.empty_like(x)
    kernel_tanh(x, got)
    exact = np.tanh(x)
    assert np.max(np.abs(got - exact) / np.maximum(np.abs(exact), 1e-300)) < 1e-10  # float32 rounding is 6e-8
    assert np.array_equal(np.signbit(got), np.signbit(x))
    share = np.mean(got.astype(np.float32) != exact.astype(np.float32))
    assert share < 1e-5
