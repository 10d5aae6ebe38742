"""Maze-bot's two robots side by side: what an agent step costs, and how closely each follows
the original Maze-bot's kinematics.

The original Maze-bot (holasjuraj/asa, ``envs/minibot_env.py``) is kinematic: two motor powers
in [-1, 1], full power on both moves 0.2 tile per agent step, the robot is 2.4/pi tiles wide so
+1/-1 turns 90 degrees in 3 steps, and walls block the motion into them. ``wheels`` is the
first MuJoCo model (two wheel servos, wheel-floor contacts, 20 x 0.01 s substeps), ``planar``
the cheap one (slide/slide/hinge joints, velocities set from the original's kinematics, wall
contacts only, a few long substeps); both are ``MazeBotVectorEnv(robot=...)``.

1. **Cost** of one agent step, ``MazeBotVectorEnv.step`` and ``run_commands``, CPU time per copy
   and agent step, median of interleaved rounds, for both robots (and the planar robot with
   other substep counts), with the ratio to ``wheels``.
2. **Skills against the original's kinematics.** The reference is this file's own integration
   of the original's differential drive (40 midpoint increments per agent step) for a disc of
   the robots' bumper radius that walls stop: after every increment the disc is pushed out of
   every wall box along the box's normal, so motion into a wall stops and motion along it goes
   on, as the original clips its position at a wall. Every bundled skill (forward, backward,
   turn_left, turn_right, the stall reference and the random ``bad`` reference) runs from many
   start poses at rest in all six mazes (half of them next to a wall); each robot's pose after
   every agent step is compared with the reference's from the same start: position error in
   tiles and heading error in degrees, and ``planar`` is compared with ``wheels`` the same way.
   Rows split the executions into free ones and those in which the reference touched a wall.
3. **Sequences**: 12 random skills from the same start, run independently by the reference and
   each robot (so errors accumulate, momentum included): pose error after every skill, and how
   often the robot ends on the reference's tile with its 90-degree heading class.
4. **Walls**: the deepest penetration of the bumper into a wall over all agent steps, and the
   number of agent steps ending with the robot's centre on a wall tile (must be 0).

The planar robot is the suite's default only if it matches the original at least as well as
``wheels`` in parts 2-4. ``measure()`` returns every figure; ``main()`` prints them.

Run: ``python benchmarks/bench_maze_robot.py [--starts 96] [--rounds 7]``; the committed output
is ``benchmarks/bench_maze_robot.txt``.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import subprocess
import time

import mujoco
import numpy as np
from maze_poses import MAZES, add_random_poses

from asa_plugin.envs.maze_bot import (
    BUMPER_RADIUS,
    PLANAR_FRAME_SKIP,
    TILE,
    TIMESTEP,
    MazeBotVectorEnv,
    maze_model,
    wall_boxes,
)

#: the original's kinematics (tiles of this world): distance at full power, robot width
STEP = 0.2 * TILE
WIDTH = 2.4 / math.pi * TILE
INCREMENTS = 40
#: (left, right) power and agent steps of each skill; ``bad`` draws a fresh uniform command
#: in [-1, 1]^2 every step (the suite's random reference skill with continuous actions)
SKILLS = {
    "forward": ((1.0, 1.0), 5),
    "backward": ((-1.0, -1.0), 5),
    "turn_left": ((-1.0, 1.0), 3),
    "turn_right": ((1.0, -1.0), 3),
    "stall": ((0.0, 0.0), 1),
    "bad": (None, 5),
}
NAMES = list(SKILLS)
PLANAR_CANDIDATES = (2, 3, 4, 5, 8)


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# ------------------------------------------------------------------------ the reference
def padded_boxes(mazes: list[int]) -> np.ndarray:
    """Wall boxes (x, y, half_x, half_y) per copy, padded with far-away boxes: (n, B, 4)."""
    boxes = [wall_boxes(MAZES[m]) for m in mazes]
    width = max(len(b) for b in boxes)
    out = np.tile(np.array([1e6, 1e6, 0.0, 0.0]), (len(mazes), width, 1))
    for i, b in enumerate(boxes):
        out[i, : len(b)] = b
    return out


def wall_gap(boxes: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Distance from each copy's bumper disc to its nearest wall box (negative: inside)."""
    dx = np.maximum(np.abs(x[:, None] - boxes[..., 0]) - boxes[..., 2], 0.0)
    dy = np.maximum(np.abs(y[:, None] - boxes[..., 1]) - boxes[..., 3], 0.0)
    return np.hypot(dx, dy).min(axis=1) - BUMPER_RADIUS


def reference_step(boxes, pose, powers) -> np.ndarray:
    """One agent step of the original's kinematics for every copy; returns whether the disc
    touched a wall. ``pose`` (n, 3) is updated in place; ``powers`` is (n, 2)."""
    left, right = powers[:, 0] * STEP, powers[:, 1] * STEP
    d_turn = (right - left) / WIDTH / INCREMENTS
    d_arc = (left + right) / 2 / INCREMENTS
    touched = np.zeros(len(pose), dtype=bool)
    for _ in range(INCREMENTS):
        heading = pose[:, 2] + d_turn / 2
        pose[:, 0] += d_arc * np.cos(heading)
        pose[:, 1] += d_arc * np.sin(heading)
        pose[:, 2] += d_turn
        for _ in range(2):  # push the disc out of every box it entered, along the box normal
            cx = np.clip(pose[:, 0, None], boxes[..., 0] - boxes[..., 2], boxes[..., 0] + boxes[..., 2])
            cy = np.clip(pose[:, 1, None], boxes[..., 1] - boxes[..., 3], boxes[..., 1] + boxes[..., 3])
            dx, dy = pose[:, 0, None] - cx, pose[:, 1, None] - cy
            dist = np.hypot(dx, dy)
            inside = dist < BUMPER_RADIUS - 1e-12
            if not inside.any():
                break
            touched |= inside.any(axis=1)
            push = np.where(inside, (BUMPER_RADIUS - dist) / np.maximum(dist, 1e-12), 0.0)
            pose[:, 0] += (dx * push).sum(axis=1)
            pose[:, 1] += (dy * push).sum(axis=1)
    return touched


# --------------------------------------------------------------------------- the robots
def start_poses(rng: np.random.Generator, count: int) -> list[tuple[int, float, float, float]]:
    """Every maze's start pose, then random poses on free tiles (half with the bumper within
    1 cm of a wall), heading a 90-degree class +- 15 degrees."""
    out = []
    for m in MAZES:
        x, y = m.tile_center(*m.start)
        out.append((m.index, x, y, math.pi / 2))
    boxes = functools.cache(lambda maze: padded_boxes([maze]))

    def gap(maze: int, x: float, y: float) -> float:
        return float(wall_gap(boxes(maze), np.array([x]), np.array([y]))[0])

    return add_random_poses(out, rng, count, gap, lambda *pose: pose)


def robot_env(robot: str, starts, frame_skip: int | None = None) -> MazeBotVectorEnv:
    """A batch with copy i at rest at start pose i (as after a reset)."""
    env = MazeBotVectorEnv(len(starts), seed=0, robot=robot, frame_skip=frame_skip)
    place(env, starts)
    return env


def place(env: MazeBotVectorEnv, starts) -> None:
    """Copy i at rest at pose ``starts[i]``; a maze's start pose is the reset state itself
    (the wheels robot's model writes its start quaternion with 9 decimals, and a change of
    1e-10 in it moves where its skills end, see ``sensitivity``)."""
    for i, (maze, x, y, yaw) in enumerate(starts):
        env.reset_at(np.array([i]))
        state = env.get_state(i)
        state["maze"] = maze
        q = np.array(maze_model(maze, env.lidar_rays, TIMESTEP, env.robot).qpos0)
        sx, sy = MAZES[maze].tile_center(*MAZES[maze].start)
        if (x, y, yaw) == (sx, sy, math.pi / 2):
            pass
        elif env.robot == "wheels":
            q[0:2] = x, y
            q[3:7] = math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)
        else:
            q = np.array([x, y, yaw])
        state["qpos"] = q
        state["qvel"] = np.zeros_like(state["qvel"])
        state["qacc_warmstart"] = np.zeros_like(state["qacc_warmstart"])
        env.set_state(i, state)


def skill_powers(names: list[str], t: int, rng: np.random.Generator) -> np.ndarray:
    """The (left, right) powers of each copy's skill at its agent step ``t``."""
    out = np.zeros((len(names), 2))
    for i, name in enumerate(names):
        command, _ = SKILLS[name]
        out[i] = rng.uniform(-1.0, 1.0, 2) if command is None else command
    return out


def run_skills(envs: dict, boxes: np.ndarray, names: list[str], seed: int):
    """Every copy executes its skill ``names[i]`` in the reference and in every env, from
    their current states; returns per-step poses and the reference's wall contacts."""
    n = len(names)
    lengths = np.array([SKILLS[k][1] for k in names])
    pose = {"reference": envs["reference"]}
    poses = {k: [] for k in envs}
    touched = np.zeros(n, dtype=bool)
    rng = np.random.default_rng(seed)
    for t in range(int(lengths.max())):
        active = lengths > t
        powers = skill_powers(names, t, rng)
        ref = pose["reference"]
        before = ref.copy()
        touched |= reference_step(boxes, ref, powers) & active
        ref[~active] = before[~active]
        for name, env in envs.items():
            if name != "reference":
                env.step(powers.astype(np.float32), active)
                poses[name].append(env.poses())
        poses["reference"].append(ref.copy())
    return {k: np.array(v) for k, v in poses.items()}, touched, lengths


def errors(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (tiles) and heading (degrees) errors of the masked steps."""
    pos = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])[mask] / TILE
    head = np.degrees(np.abs(wrap(a[..., 2] - b[..., 2])))[mask]
    return pos, head


def summary(values: np.ndarray) -> dict[str, float]:
    if values.size == 0:
        return {"mean": 0.0, "p99": 0.0, "max": 0.0, "n": 0}
    return {"mean": float(values.mean()), "p99": float(np.quantile(values, 0.99)),
            "max": float(values.max()), "n": int(values.size)}


def wall_stats(env: MazeBotVectorEnv, boxes: np.ndarray, stats: dict) -> None:
    p = env.poses()
    gap = wall_gap(boxes, p[:, 0], p[:, 1])
    stats["penetration"] = max(stats.get("penetration", 0.0), float(-gap.min()))
    stats["steps"] = stats.get("steps", 0) + len(p)
    on_wall = [MAZES[m].is_wall(*MAZES[m].tile_of(x, y)) for m, (x, y, _) in
               zip(env.maze_indices(), p)]
    stats["on_wall_tile"] = stats.get("on_wall_tile", 0) + int(sum(on_wall))


# ------------------------------------------------------------------------------- parts
def skills_part(starts, robots: dict[str, int | None]) -> dict:
    """Part 2 (every skill from rest at every start) and the wall figures of part 4."""
    mazes = [s[0] for s in starts]
    boxes = padded_boxes(mazes)
    steps: dict[str, dict[str, list]] = {}
    walls: dict[str, dict] = {r: {} for r in robots}
    for k, name in enumerate(NAMES):
        envs = {r: robot_env(kind(r), starts, fs) for r, fs in robots.items()}
        envs["reference"] = np.array([[x, y, yaw] for _, x, y, yaw in starts])
        poses, touched, lengths = run_skills(envs, boxes, [name] * len(starts), seed=k)
        for r, env in envs.items():
            if r != "reference":
                wall_stats(env, boxes, walls[r])
        mask = np.arange(poses["reference"].shape[0])[:, None] < lengths[None, :]
        for label, wall in (("free", ~touched), ("wall", touched)):
            m = mask & wall[None, :]
            for r in robots:
                pos, head = errors(poses[r], poses["reference"], m)
                steps.setdefault(f"{r} vs original", {}).setdefault((name, label), []).append(
                    (pos, head))
            if "wheels" in robots and "planar" in robots:
                pos, head = errors(poses["planar"], poses["wheels"], m)
                steps.setdefault("planar vs wheels", {}).setdefault((name, label), []).append(
                    (pos, head))
        if name == "forward":
            ends = {r: poses[r][-1, 0] for r in poses}
        if name == "turn_left":
            turns = {r: poses[r][-1, 0, 2] for r in poses}
    table = {}
    for comparison, rows in steps.items():
        for (name, label), parts in rows.items():
            pos = np.concatenate([p for p, _ in parts])
            head = np.concatenate([h for _, h in parts])
            table[(comparison, name, label)] = {"pos": summary(pos), "head": summary(head)}
    x0, y0, yaw0 = starts[0][1:]  # maze 0's start: free tiles ahead
    calibration = {
        r: {"forward_tiles": float(math.hypot(ends[r][0] - x0, ends[r][1] - y0) / TILE),
            "turn_left_deg": float(math.degrees(wrap(turns[r] - yaw0)))}
        for r in ends
    }
    return {"steps": table, "walls": walls, "calibration": calibration}


def sensitivity(robots: dict[str, int | None], tilt: float = 1e-9) -> dict:
    """How far apart a skill from maze 0's start ends when the start heading differs by
    ``tilt`` radians: (tiles, degrees) after forward (5 steps) and turn_left (3 steps)."""
    maze = MAZES[0]
    sx, sy = maze.tile_center(*maze.start)
    starts = [(0, sx, sy, math.pi / 2), (0, sx, sy, math.pi / 2 + tilt)]
    out = {}
    for r, fs in robots.items():
        row = {}
        for name in ("forward", "turn_left"):
            env = robot_env(kind(r), starts, fs)
            command, n = SKILLS[name]
            env.run_commands(np.arange(2), np.tile(command, (2, 1)), n)
            a, b = env.poses()
            row[name] = (float(math.hypot(a[0] - b[0], a[1] - b[1]) / TILE),
                         float(math.degrees(abs(wrap(a[2] - b[2])))))
        out[r] = row
    return out


def kind(label: str) -> str:
    return "wheels" if label == "wheels" else "planar"


def sequence_part(starts, robots: dict[str, int | None], length: int, seed: int) -> dict:
    """Part 3: ``length`` random skills from each start, run independently."""
    rng = np.random.default_rng(seed)
    sequences = [[NAMES[i] for i in rng.integers(len(NAMES), size=length)] for _ in starts]
    mazes = [s[0] for s in starts]
    boxes = padded_boxes(mazes)
    envs = {r: robot_env(kind(r), starts, fs) for r, fs in robots.items()}
    envs["reference"] = np.array([[x, y, yaw] for _, x, y, yaw in starts])
    walls: dict[str, dict] = {r: {} for r in robots}
    pos = {r: [] for r in robots}
    head = {r: [] for r in robots}
    same = {r: [] for r in robots}
    for k in range(length):
        poses, _, _ = run_skills(envs, boxes, [s[k] for s in sequences], seed=1000 + k)
        ref = poses["reference"][-1]
        for r in robots:
            wall_stats(envs[r], boxes, walls[r])
            end = poses[r][-1]
            pos[r].append(np.hypot(end[:, 0] - ref[:, 0], end[:, 1] - ref[:, 1]) / TILE)
            head[r].append(np.degrees(np.abs(wrap(end[:, 2] - ref[:, 2]))))
            same[r].append([
                MAZES[m].tile_of(a[0], a[1]) == MAZES[m].tile_of(b[0], b[1])
                and round(a[2] / (math.pi / 2)) % 4 == round(b[2] / (math.pi / 2)) % 4
                for m, a, b in zip(mazes, end, ref)
            ])
    return {r: {"pos": summary(np.concatenate(pos[r])), "head": summary(np.concatenate(head[r])),
                "pos_last": summary(pos[r][-1]), "same": float(np.mean(same[r])),
                "walls": walls[r]} for r in robots}


def cost_part(robots: dict[str, int | None], num_envs: int, rounds: int) -> dict:
    """Part 1: CPU time per copy and agent step of ``step`` and ``run_commands``."""
    rng = np.random.default_rng(0)
    starts = start_poses(rng, num_envs)
    num_envs = len(starts)  # every maze's start pose is among them
    envs = {r: robot_env(kind(r), starts, fs) for r, fs in robots.items()}
    for env in envs.values():  # leave the start poses the same way in every env
        for name in ("forward", "turn_left", "forward"):
            command, n = SKILLS[name]
            env.run_commands(np.arange(num_envs), np.tile(command, (num_envs, 1)), n)
    states = {r: [env.get_state(i) for i in range(num_envs)] for r, env in envs.items()}
    agent_steps = 5
    cases = {}
    for r, env in envs.items():
        for label, command in (("turn", (1.0, -1.0)), ("forward", (1.0, 1.0))):
            actions = np.tile(np.array(command, dtype=np.float32), (num_envs, 1))

            def stepped(env=env, actions=actions):
                for _ in range(agent_steps):
                    env.step(actions)

            def whole(env=env, actions=actions):
                env.run_commands(np.arange(num_envs), actions, agent_steps)

            cases[(r, "step", label)] = stepped
            cases[(r, "run_commands", label)] = whole
    times: dict[tuple, list[float]] = {k: [] for k in cases}
    for _ in range(rounds):
        for key, fn in cases.items():
            env = envs[key[0]]
            for i, s in enumerate(states[key[0]]):
                env.set_state(i, s)
            t0 = time.thread_time()  # CPU time: other jobs on the machine do not count
            fn()
            times[key].append((time.thread_time() - t0) / (num_envs * agent_steps) * 1e6)
    med = {k: float(np.median(v)) for k, v in times.items()}
    substep = {}
    for r, env in envs.items():
        c = env._copies[0]
        d = mujoco.MjData(c.physics)
        mujoco.mj_copyData(d, c.physics, c.data)
        samples = []
        for _ in range(rounds):
            t0 = time.thread_time()
            mujoco.mj_step(c.physics, d, nstep=200)
            samples.append((time.thread_time() - t0) / 200 * 1e6)
        substep[r] = {"us": float(np.median(samples)), "frame_skip": env.frame_skip,
                      "timestep": float(c.physics.opt.timestep)}
    return {"us": med, "substep": substep}


def measure(starts: int = 96, rounds: int = 7, num_envs: int = 16, seq_length: int = 12,
            candidates: tuple[int, ...] = PLANAR_CANDIDATES) -> dict:
    """Every figure of parts 1-4 (see the module docstring) as a dict."""
    robots: dict[str, int | None] = {"wheels": None, "planar": None}
    robots.update({f"planar x{fs}": fs for fs in candidates if fs != PLANAR_FRAME_SKIP})
    rng = np.random.default_rng(1)
    poses = start_poses(rng, starts)
    return {
        "uptime_start": uptime(),
        "cost": cost_part(robots, num_envs, rounds),
        "skills": skills_part(poses, robots),
        "sequences": sequence_part(poses, robots, seq_length, seed=2),
        "sensitivity": sensitivity(robots),
        "uptime_end": uptime(),
        "starts": starts,
    }


# ---------------------------------------------------------------------------- printing
def report(fig: dict) -> None:
    print(f"# Maze-bot robots benchmark (mujoco {mujoco.__version__}, cpus {os.cpu_count()})")
    print(f"uptime at start: {fig['uptime_start']}")
    cost = fig["cost"]
    robots = list(cost["substep"])
    print("\n## 1. Cost of one agent step (CPU microseconds per copy and agent step, median of "
          "interleaved rounds; 5 agent steps of a command from the same states)")
    print(f"{'robot':12s} {'substeps':>14s} {'mj_step us':>10s} {'step turn':>10s} "
          f"{'step fwd':>9s} {'run_cmd turn':>12s} {'run_cmd fwd':>11s} {'wheels/this':>11s}")
    base = cost["us"][("wheels", "step", "turn")]
    for r in robots:
        s = cost["substep"][r]
        us = cost["us"]
        print(f"{r:12s} {s['frame_skip']:4d} x {s['timestep']:.4f} s {s['us']:10.2f} "
              f"{us[(r, 'step', 'turn')]:10.1f} {us[(r, 'step', 'forward')]:9.1f} "
              f"{us[(r, 'run_commands', 'turn')]:12.1f} {us[(r, 'run_commands', 'forward')]:11.1f} "
              f"x{base / us[(r, 'step', 'turn')]:10.2f}")
    sk = fig["skills"]
    print(f"\n## 2. Skills from rest at {fig['starts']} start poses in 6 mazes, pose after every "
          "agent step against the original's kinematics (and planar against wheels)")
    print("calibration from maze 0's start: forward 5 steps (tiles), turn_left 3 steps (deg): "
          + ", ".join(f"{r} {c['forward_tiles']:.4f} / {c['turn_left_deg']:.2f}"
                      for r, c in sk["calibration"].items()))
    print("a start heading 1e-9 rad off moves the skill's end by (tiles, deg): " + ", ".join(
        f"{r} forward {v['forward'][0]:.2g} / {v['forward'][1]:.2g}, turn_left "
        f"{v['turn_left'][0]:.2g} / {v['turn_left'][1]:.2g}"
        for r, v in fig["sensitivity"].items()))
    print(f"{'comparison':22s} {'skill':10s} {'where':5s} {'steps':>6s} {'pos mean':>9s} "
          f"{'p99':>7s} {'max':>7s} {'head mean':>9s} {'p99':>7s} {'max':>7s}")
    for (comparison, name, label), e in sk["steps"].items():
        if e["pos"]["n"] == 0:
            continue
        p, h = e["pos"], e["head"]
        print(f"{comparison:22s} {name:10s} {label:5s} {p['n']:6d} {p['mean']:9.4f} {p['p99']:7.4f} "
              f"{p['max']:7.4f} {h['mean']:9.2f} {h['p99']:7.2f} {h['max']:7.2f}")
    seq = fig["sequences"]
    print("\n## 3. Sequences of random skills from the same starts, run independently: error "
          "against the original after every skill (tiles, degrees), after the last one, and "
          "the share of skills ending on the original's tile and 90-degree heading class")
    print(f"{'robot':12s} {'pos mean':>9s} {'p99':>7s} {'head mean':>9s} {'p99':>7s} "
          f"{'last pos mean':>13s} {'same tile+class':>15s}")
    for r, e in seq.items():
        print(f"{r:12s} {e['pos']['mean']:9.4f} {e['pos']['p99']:7.4f} {e['head']['mean']:9.2f} "
              f"{e['head']['p99']:7.2f} {e['pos_last']['mean']:13.4f} {e['same']:15.1%}")
    print("\n## 4. Walls over all agent steps of parts 2 and 3: deepest bumper penetration (mm), "
          "agent steps ending with the centre on a wall tile")
    for r in robots:
        a, b = sk["walls"][r], seq[r]["walls"]
        print(f"{r:12s} penetration {1000 * max(a['penetration'], b['penetration']):6.2f} mm   "
              f"on a wall tile {a['on_wall_tile'] + b['on_wall_tile']} of "
              f"{a['steps'] + b['steps']} agent steps")
    print(f"\nuptime at end: {fig['uptime_end']}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=96, help="start poses of parts 2-4")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--sequence-length", type=int, default=12)
    args = parser.parse_args()
    report(measure(args.starts, args.rounds, args.num_envs, args.sequence_length))


if __name__ == "__main__":
    main()
