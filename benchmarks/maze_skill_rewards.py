"""Can the skill factory learn Maze-bot's missing turn-right? Rewards compared side by side.

Builds the candidate ASA is expected to find in Maze-bot (paper: "forward then several
turn-lefts", a right turn in disguise) by hand: ``count`` start states reached by random
walks of the suite's skills, each followed by three ``turn_left`` executions (270 degrees
counter-clockwise = 90 degrees clockwise); the end observations are the LIDAR readings after
them. phi is fitted on all high-level observations of those walks, as the runner fits it on a
batch. Then it trains the same SB3 skill factory (maze_bot.yaml's settings, fewer iterations)
with each reward and prints the training success rate and the *execution* success: the
share of start states from which the trained skill, run deterministically under the
``end_region`` stop function (``--eps``, t_max 20), ends inside the end region of its own
target. The hand-made turn-right (``ideal``) is scored the same way for reference.

With ``--warm-start replay`` the factory first fits its policy to replays of the candidate's
own skills from its start states (``asa_plugin.training.demonstrations``). With ``--time-feature off,on`` the factory is run without and with the time feature (the
policy also sees the share of its horizon taken so far), side by side; ``--sequence`` picks
another candidate (skill names of the suite, e.g. ``turn_left,backward``).

    python benchmarks/maze_skill_rewards.py [--iterations 60] [--count 80] [--rewards hypercube,shaped]
        [--time-feature off,on] [--warm-start none,replay] [--sequence ...] [--discrete]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from asa_plugin.contracts.protocols import SkillTrainingContext
from asa_plugin.contracts.records import Candidate
from asa_plugin.envs.maze_bot_suite import MazeBotSuite
from asa_plugin.training.normalization import RunningNormalizer, within_hypercube
from asa_plugin.training.rewards import HypercubeReward, ShapedHypercubeReward
from asa_plugin.training.sb3 import SB3SkillFactory
from asa_plugin.training.stop_functions import EndRegion

SKILL_INDEX = {"forward": 0, "backward": 1, "turn_left": 2}


def run_skill(batch, skill, slots: np.ndarray, cap: int) -> tuple[np.ndarray, np.ndarray]:
    """Execute ``skill`` in ``slots`` of ``batch`` until its stop fires or ``cap`` steps."""
    n = batch.num_envs
    obs = np.asarray(batch.observations(), dtype=np.float64)
    skill.begin(slots, obs[slots].astype(np.float32))
    running = np.zeros(n, dtype=bool)
    running[slots] = True
    actions = np.zeros((n, 2), dtype=np.float32)
    steps = np.zeros(n, dtype=np.int64)
    for _ in range(cap):
        live = np.flatnonzero(running)
        if not live.size:
            break
        actions[live] = skill.act(obs[live].astype(np.float32), steps[live], live)
        obs, _, _ = batch.step(actions, running)
        obs = np.asarray(obs, dtype=np.float64)
        steps[live] += 1
        fired = np.asarray(skill.stop_function.should_stop(obs[live], steps[live], live), dtype=bool)
        running[live[fired]] = False
    return obs, steps


def build_candidate(suite: MazeBotSuite, count: int, seed: int, sequence: tuple[int, ...]):
    """(candidate, normalizer): start states after random walks, ends after ``sequence``."""
    rng = np.random.default_rng(seed)
    skills = suite.skills()
    batch = suite.make_vector_env(count, seed=seed)
    for skill in skills:
        skill.reset(count, rng)
    all_slots = np.arange(count)
    seen = [np.asarray(batch.observations(), dtype=np.float64)]
    for _ in range(int(rng.integers(2, 6))):  # a few random skills so starts vary
        choice = rng.integers(len(skills), size=count)
        for k in np.unique(choice):
            obs, _ = run_skill(batch, skills[k], all_slots[choice == k], 20)
        seen.append(obs.copy())
    start_states = [batch.get_state(i) for i in range(count)]
    start_obs = np.asarray(batch.observations(), dtype=np.float64)
    for k in sequence:
        obs, _ = run_skill(batch, skills[k], all_slots, 20)
        seen.append(obs.copy())
    end_obs = obs.copy()
    normalizer = RunningNormalizer.fit(np.concatenate(seen))
    candidate = Candidate(
        skills=tuple(sequence), count=count, null_count=1.0, f_score=float(count),
        start_observations=start_obs, end_observations=end_obs, start_states=start_states,
    )
    return candidate, normalizer


def execution_success(suite, trained, candidate, normalizer, eps: float, t_max: int, seed: int):
    """Share of start states from which the skill stops inside its own target's region."""
    count = candidate.count
    batch = suite.make_vector_env(count, seed=seed + 1)
    for i, state in enumerate(candidate.start_states):
        batch.set_state(i, state)
    skill = trained.skill
    skill.reset(count, np.random.default_rng(seed))
    obs, steps = run_skill(batch, skill, np.arange(count), t_max)
    own = within_hypercube(normalizer, obs, candidate.end_observations, eps)
    return float(own.mean()), float(np.median(steps))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=60)
    parser.add_argument("--steps", type=int, default=2500)
    parser.add_argument("--count", type=int, default=80)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rewards", default="hypercube,shaped")
    parser.add_argument("--eps", type=float, default=0.1, help="reward and end-region eps")
    parser.add_argument("--time-feature", default="off", help="off, on, or off,on")
    parser.add_argument("--sequence", default="turn_left,turn_left,turn_left")
    parser.add_argument("--warm-start", default="none", help="none, replay, or none,replay")
    parser.add_argument("--discrete", action="store_true",
                        help="MultiDiscrete {-1, 0, 1} wheel commands (suite discrete_actions)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    suite = MazeBotSuite(discrete_actions=args.discrete)
    names = args.sequence.split(",")
    unknown = [n for n in names if n not in SKILL_INDEX]
    if unknown:
        parser.error(f"--sequence: unknown skill {unknown[0]!r}; use {', '.join(SKILL_INDEX)}")
    sequence = tuple(SKILL_INDEX[n] for n in names)
    candidate, normalizer = build_candidate(suite, args.count, args.seed, sequence)
    stop = EndRegion(candidate.end_observations, normalizer, eps=args.eps, t_max=20)
    print(f"candidate: {args.sequence} from {candidate.count} start states; skill factory TRPO "
          f"(64, 64), {args.iterations} iterations x {args.steps} steps, horizon 50, eps {args.eps}")
    print(f"{'reward':>22} {'train success (last 10 it)':>28} {'execution success':>18} "
          f"{'median steps':>12} {'seconds':>8}")
    # references: the hand-made turn-right (3 steps) and the sequence itself, replayed
    for label, make in (("ideal", lambda: suite.reference_skills()["ideal"]),):
        batch = suite.make_vector_env(candidate.count, seed=args.seed + 1)
        for i, state in enumerate(candidate.start_states):
            batch.set_state(i, state)
        skill = make()
        skill.reset(candidate.count, np.random.default_rng(args.seed))
        obs, steps = run_skill(batch, skill, np.arange(candidate.count), 20)
        hit = within_hypercube(normalizer, obs, candidate.end_observations, args.eps).mean()
        print(f"{label:>22} {'-':>28} {hit:>18.3f} {np.median(steps):>12.0f} {'-':>8}")
    runs = [(name, tf, ws) for ws in args.warm_start.split(",")
            for tf in args.time_feature.split(",") for name in args.rewards.split(",")]
    for name, tf, ws in runs:
        reward = {"hypercube": HypercubeReward(args.eps),
                  "shaped": ShapedHypercubeReward(args.eps)}[name]
        factory = SB3SkillFactory(algorithm="trpo", net_arch=[64, 64], iterations=args.iterations,
                                  steps_per_iteration=args.steps, horizon=50, num_envs=16,
                                  time_feature=tf == "on", warm_start=ws)
        context = SkillTrainingContext(
            make_vector_env=suite.make_vector_env, reward=reward, normalizer=normalizer,
            stop_function=stop, seed=args.seed, name=f"turn_right_{name}",
            skills=suite.skills(), skill_cap=20,
        )
        started = time.perf_counter()
        trained = factory(candidate, context)
        seconds = time.perf_counter() - started
        train = np.mean([c["success_rate"] for c in trained.curve[-10:]])
        success, median_steps = execution_success(suite, trained, candidate, normalizer, args.eps,
                                                  20, args.seed)
        label = f"{name}{'+time' if tf == 'on' else ''}{'+replay' if ws == 'replay' else ''}"
        print(f"{label:>22} {train:>28.3f} {success:>18.3f} {median_steps:>12.0f} {seconds:>8.0f}")


if __name__ == "__main__":
    main()
