"""Maze-bot physics: what one agent step costs, and whether cheaper physics settings keep the skills.

Three parts, every timing measured side by side in one run (interleaved rounds, medians):

1. **Cost of one agent step** as ``MazeBotVectorEnv.step`` takes it: the physics substeps
   (``mj_step``; also split by MuJoCo's own timers), the LIDAR reading, the observation, the
   goal test and the rest (Python bookkeeping), and the same agent step taken inside
   ``MazeBotVectorEnv.run_commands`` (a whole command per call, LIDAR read once at its end).
2. **Accuracy of candidate physics settings** against today's (0.01 s x 20 substeps,
   implicitfast, Newton solver, tolerance 1e-8): the fixed skills (forward and backward 5 steps,
   turn_left and turn_right 3 steps) from many start poses in all six mazes, half of them with
   the bumper within 1 cm of a wall, and random sequences of them. Per skill, the candidate
   starts from the reference's own state (so errors do not accumulate) and its end pose is
   compared with the reference's: position error in tiles, heading error in degrees, and
   whether it ends on the same tile with the same 90-degree heading class. Long sequences
   (30 skills) are run independently and compared after every skill. The calibration columns
   are what ``tests/test_maze_bot.py`` checks: a forward from rest (tiles) and a turn_left
   from rest (degrees).
3. **Strategies** of ``run_commands`` (loop, threads, rollout) against ticking the same
   commands with masked ``step`` calls.

Tolerance (a candidate passes if all hold): over all skill executions, the 99th percentile of
the position error is below 0.02 tile and of the heading error below 1 degree, and >= 99% of
the skills end on the reference's tile and heading class. Rows marked ``model`` change the
robot (wheel armature), not a numerical setting; they are shown for comparison only.

Run: ``python benchmarks/bench_maze_physics.py [--starts 120] [--rounds 7]``; the committed
output is ``benchmarks/bench_maze_physics.txt``.
"""

from __future__ import annotations

import argparse
import copy
import math
import os
import subprocess
import time
from dataclasses import dataclass, field

import mujoco
import numpy as np
from maze_poses import MAZES, add_random_poses

from asa_plugin.envs.maze_bot import (
    BUMPER_RADIUS,
    DEFAULT_FRAME_SKIP,
    MAX_WHEEL_SPEED,
    TILE,
    TIMESTEP,
    WHEEL_RADIUS,
    MazeBotVectorEnv,
    maze_xml,
    wall_boxes,
)

COMMANDS = {
    "forward": ((1.0, 1.0), 5),
    "backward": ((-1.0, -1.0), 5),
    "turn_left": ((-1.0, 1.0), 3),
    "turn_right": ((1.0, -1.0), 3),
}
NAMES = list(COMMANDS)
INTEGRATORS = {"euler": 0, "rk4": 1, "implicit": 2, "implicitfast": 3}
SOLVERS = {"pgs": 0, "cg": 1, "newton": 2}
D = mujoco.mjtDisableBit
UNUSED = int(
    D.mjDSBL_FRICTIONLOSS | D.mjDSBL_LIMIT | D.mjDSBL_EQUALITY | D.mjDSBL_SPRING
    | D.mjDSBL_MIDPHASE | D.mjDSBL_CLAMPCTRL | D.mjDSBL_FILTERPARENT
)


def uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return f"load average {os.getloadavg()}"


# --------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class Setting:
    name: str
    timestep: float = TIMESTEP
    frame_skip: int = DEFAULT_FRAME_SKIP
    integrator: str = "implicitfast"
    solver: str = "newton"
    tolerance: float | None = None
    iterations: int | None = None
    ls_iterations: int | None = None
    disable: int = 0
    armature: float = 0.0  # a model change, not a setting
    kind: str = "setting"
    models: dict = field(default_factory=dict, compare=False, hash=False, repr=False)

    def model(self, maze: int):
        if maze not in self.models:
            xml = maze_xml(MAZES[maze], 16, self.timestep)
            if self.armature:
                xml = xml.replace('damping="0.001"', f'damping="0.001" armature="{self.armature}"')
            m = mujoco.MjModel.from_xml_string(xml)
            m.opt.disableflags |= int(D.mjDSBL_SENSOR) | self.disable
            m.opt.integrator = INTEGRATORS[self.integrator]
            m.opt.solver = SOLVERS[self.solver]
            if self.tolerance is not None:
                m.opt.tolerance = self.tolerance
            if self.iterations is not None:
                m.opt.iterations = self.iterations
            if self.ls_iterations is not None:
                m.opt.ls_iterations = self.ls_iterations
            self.models[maze] = m
        return self.models[maze]


REFERENCE = Setting("today: 0.01 x 20 implicitfast")
CANDIDATES = [
    Setting("  same, solver tolerance 1e-10", tolerance=1e-10),
    Setting("  same, solver tolerance 1e-6", tolerance=1e-6),
    Setting("  same, ls_iterations 10", ls_iterations=10),
    Setting("  same, CG solver", solver="cg"),
    Setting("  same, PGS solver", solver="pgs"),
    Setting("  same, midphase off (new default)", disable=int(D.mjDSBL_MIDPHASE)),
    Setting("  same, unused features off (+midphase)", disable=UNUSED),
    Setting("0.01 x 20 Euler", integrator="euler"),
    Setting("0.0125 x 16 implicitfast", timestep=0.0125, frame_skip=16),
    Setting("0.02 x 10 implicitfast", timestep=0.02, frame_skip=10),
    Setting("0.02 x 10 Euler", timestep=0.02, frame_skip=10, integrator="euler"),
    Setting("0.02 x 10 RK4", timestep=0.02, frame_skip=10, integrator="rk4"),
    Setting("0.04 x 5 implicitfast", timestep=0.04, frame_skip=5),
    Setting("0.04 x 5 implicit", timestep=0.04, frame_skip=5, integrator="implicit"),
    Setting("0.04 x 5 Euler", timestep=0.04, frame_skip=5, integrator="euler"),
    Setting("0.04 x 5 RK4", timestep=0.04, frame_skip=5, integrator="rk4"),
    Setting("0.05 x 4 implicitfast", timestep=0.05, frame_skip=4),
    Setting("0.005 x 40 (finer)", timestep=0.005, frame_skip=40, kind="finer"),
    Setting("0.002 x 100 (finer)", timestep=0.002, frame_skip=100, kind="finer"),
    Setting("0.02 x 10, wheel armature 0.002", timestep=0.02, frame_skip=10, armature=0.002,
            kind="model"),
    Setting("0.04 x 5, wheel armature 0.005", timestep=0.04, frame_skip=5, armature=0.005,
            kind="model"),
]


# ----------------------------------------------------------------------- start states
def yaw_of(q: np.ndarray) -> float:
    w, x, y, z = q[3:7]
    return math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def bumper_gap(maze: int, x: float, y: float) -> float:
    """Distance from the bumper sphere to the nearest wall box (negative: overlapping)."""
    gap = math.inf
    for bx, by, hx, hy in wall_boxes(MAZES[maze]):
        gap = min(gap, math.hypot(max(abs(x - bx) - hx, 0.0), max(abs(y - by) - hy, 0.0)))
    return gap - BUMPER_RADIUS


def start_states(rng: np.random.Generator, count: int) -> list[tuple[int, np.ndarray]]:
    """Robots at rest (as after a reset): every maze's start pose, then random poses on free
    tiles (half with the bumper within 1 cm of a wall), heading a 90-degree class +- 15."""
    out = []
    for maze in range(len(MAZES)):
        m = mujoco.MjModel.from_xml_string(maze_xml(MAZES[maze], 16))
        out.append((maze, m.qpos0.copy()))

    def rest_state(maze: int, x: float, y: float, yaw: float) -> tuple[int, np.ndarray]:
        q = np.zeros(9)
        q[0:3] = x, y, WHEEL_RADIUS
        q[3], q[6] = math.cos(yaw / 2), math.sin(yaw / 2)
        return maze, q

    return add_random_poses(out, rng, count, bumper_gap, rest_state)


def place(m, d, qpos, qvel=None, warm=None) -> None:
    mujoco.mj_resetData(m, d)
    d.qpos[:] = qpos
    if qvel is not None:
        d.qvel[:] = qvel
    if warm is not None:
        d.qacc_warmstart[:] = warm


def command(m, d, name: str, frame_skip: int) -> None:
    cmd, n = COMMANDS[name]
    d.ctrl[:] = np.asarray(cmd) * MAX_WHEEL_SPEED
    for _ in range(n):
        mujoco.mj_step(m, d, nstep=frame_skip)


def tile_and_class(maze: int, d) -> tuple:
    yaw = yaw_of(d.qpos)
    return MAZES[maze].tile_of(d.qpos[0], d.qpos[1]), round(yaw / (math.pi / 2)) % 4


def bumper_touches(m, d) -> bool:
    bumper = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "bumper")
    return any(bumper in (d.contact.geom1[i], d.contact.geom2[i]) for i in range(d.ncon))


# ------------------------------------------------------------------------- accuracy
def reference_runs(starts, sequences):
    """The reference's state before every skill, its end pose, tile/class, wall contact."""
    runs = []
    for (maze, q), seq in zip(starts, sequences):
        m = REFERENCE.model(maze)
        d = mujoco.MjData(m)
        place(m, d, q)
        rows = []
        for name in seq:
            before = (d.qpos.copy(), d.qvel.copy(), d.qacc_warmstart.copy())
            cmd, n = COMMANDS[name]
            d.ctrl[:] = np.asarray(cmd) * MAX_WHEEL_SPEED
            touched = False
            for _ in range(n):
                mujoco.mj_step(m, d, nstep=REFERENCE.frame_skip)
                touched |= bumper_touches(m, d)
            rows.append((name, before, (d.qpos[0], d.qpos[1], yaw_of(d.qpos)),
                         tile_and_class(maze, d), touched))
        runs.append((maze, rows))
    return runs


def per_skill_errors(setting: Setting, runs) -> dict[str, float]:
    pos, head, same, wall = [], [], [], []
    for maze, rows in runs:
        m = setting.model(maze)
        d = mujoco.MjData(m)
        for name, (q, v, w), (x, y, yaw), tc, touched in rows:
            place(m, d, q, v, w)
            command(m, d, name, setting.frame_skip)
            if np.isfinite(d.qpos).all():
                pos.append(math.hypot(d.qpos[0] - x, d.qpos[1] - y) / TILE)
                head.append(abs(math.degrees(wrap(yaw_of(d.qpos) - yaw))))
            else:  # diverged
                pos.append(math.inf)
                head.append(180.0)
            same.append(tile_and_class(maze, d) == tc)
            wall.append(touched)
    pos, head, wall = np.array(pos), np.array(head), np.array(wall)
    return {
        "pos_p50": float(np.median(pos)),
        "pos_p99": float(np.quantile(pos, 0.99)),
        "pos_max": float(pos.max()),
        "head_p50": float(np.median(head)),
        "head_p99": float(np.quantile(head, 0.99)),
        "head_max": float(head.max()),
        "wall_pos_p99": float(np.quantile(pos[wall], 0.99)) if wall.any() else 0.0,
        "wall_head_p99": float(np.quantile(head[wall], 0.99)) if wall.any() else 0.0,
        "same": float(np.mean(same)),
        "n": len(pos),
        "n_wall": int(wall.sum()),
    }


def sequence_agreement(setting: Setting, starts, sequences) -> float:
    agree = total = 0
    for (maze, q), seq in zip(starts, sequences):
        mr, ms = REFERENCE.model(maze), setting.model(maze)
        dr, ds = mujoco.MjData(mr), mujoco.MjData(ms)
        place(mr, dr, q)
        place(ms, ds, q)
        for name in seq:
            command(mr, dr, name, REFERENCE.frame_skip)
            command(ms, ds, name, setting.frame_skip)
            agree += tile_and_class(maze, dr) == tile_and_class(maze, ds)
            total += 1
    return agree / total


def calibration(setting: Setting) -> tuple[float, float]:
    """Forward from maze 0's start (tiles) and turn_left from rest (degrees)."""
    m = setting.model(0)
    d = mujoco.MjData(m)
    place(m, d, m.qpos0)
    command(m, d, "forward", setting.frame_skip)
    forward = (d.qpos[1] - m.qpos0[1]) / TILE
    place(m, d, m.qpos0)
    command(m, d, "turn_left", setting.frame_skip)
    return float(forward), math.degrees(wrap(yaw_of(d.qpos) - yaw_of(m.qpos0)))


def physics_speed(settings: list[Setting], runs, rounds: int) -> dict[str, float]:
    """Median microseconds of mj_step per agent step replaying the same skills, interleaved."""
    work = [(maze, name, before) for maze, rows in runs[:24] for name, before, *_ in rows]
    datas = {(s.name, maze): mujoco.MjData(s.model(maze)) for s in settings for maze in range(6)}
    times: dict[str, list[float]] = {s.name: [] for s in settings}
    for _ in range(rounds):
        for s in settings:
            spent, steps = 0.0, 0
            for maze, name, (q, v, _) in work:
                m, d = s.model(maze), datas[(s.name, maze)]
                place(m, d, q, v)
                cmd, n = COMMANDS[name]
                d.ctrl[:] = np.asarray(cmd) * MAX_WHEEL_SPEED
                t0 = time.thread_time()
                for _ in range(n):
                    mujoco.mj_step(m, d, nstep=s.frame_skip)
                spent += time.thread_time() - t0
                steps += n
            times[s.name].append(spent / steps * 1e6)
    return {k: float(np.median(v)) for k, v in times.items()}


def passes(e: dict[str, float]) -> bool:
    return e["pos_p99"] < 0.02 and e["head_p99"] < 1.0 and e["same"] >= 0.99


def accuracy_part(args) -> None:
    rng = np.random.default_rng(0)
    starts = start_states(rng, args.starts)
    sequences = [[NAMES[k] for k in rng.integers(4, size=6)] for _ in starts]
    long_starts = start_states(np.random.default_rng(1), args.starts // 2)
    long_sequences = [[NAMES[k] for k in rng.integers(4, size=30)] for _ in long_starts]
    runs = reference_runs(starts, sequences)
    settings = [REFERENCE, *CANDIDATES]
    speed = physics_speed(settings, runs, args.rounds)
    n_skills = sum(len(r) for _, r in runs)
    n_wall = sum(t for _, r in runs for *_, t in r)
    print(f"\n## 2. Accuracy against today's physics ({len(starts)} starts in 6 mazes x 6 skills "
          f"= {n_skills} skill executions, {n_wall} touching a wall; {len(long_starts)} "
          "sequences of 30 skills)")
    print("per skill from the reference's state: position error (tile) p50/p99/max, heading "
          "error (deg) p50/p99/max, p99 of both in wall contact, same tile+class; long: same "
          "tile+class after every skill of the 30-skill sequences; calib: forward from rest "
          "(tile), turn_left from rest (deg); us: mj_step per agent step (median), x: speed vs "
          "today")
    header = (f"{'setting':36s} {'pos p50':>7s} {'p99':>6s} {'max':>6s} {'head p50':>8s} "
              f"{'p99':>6s} {'max':>6s} {'wall pos':>8s} {'head':>6s} {'same':>6s} {'long':>6s} "
              f"{'calib fwd':>9s} {'turn':>6s} {'us':>6s} {'x':>5s}  within tolerance")
    print(header)
    print("-" * len(header))
    ref_us = speed[REFERENCE.name]
    faster = []
    for s in settings:
        e = per_skill_errors(s, runs)
        long = sequence_agreement(s, long_starts, long_sequences)
        fwd, turn = calibration(s)
        verdict = "reference" if s is REFERENCE else ("yes" if passes(e) else "no")
        if s.kind != "setting":
            verdict += f" ({s.kind})"
        print(f"{s.name:36s} {e['pos_p50']:7.4f} {e['pos_p99']:6.3f} {min(e['pos_max'], 99):6.3f} "
              f"{e['head_p50']:8.2f} {e['head_p99']:6.2f} {e['head_max']:6.1f} "
              f"{e['wall_pos_p99']:8.3f} {e['wall_head_p99']:6.1f} {e['same']:6.1%} {long:6.1%} "
              f"{fwd:9.3f} {turn:6.1f} {speed[s.name]:6.1f} {ref_us / speed[s.name]:5.2f}  {verdict}",
              flush=True)
        gain = ref_us / speed[s.name]
        if s is not REFERENCE and s.kind == "setting" and passes(e) and gain > 1.05:
            faster.append(f"{s.name.strip()} x{gain:.2f}")
    print("within tolerance and more than 5% faster than today: " + (", ".join(faster) or "none"))


# ----------------------------------------------------------------------------- cost
def warmed_batch(num_envs: int, seed: int, **kwargs) -> MazeBotVectorEnv:
    """A batch whose copies drove a few random skills (momentum, varied poses)."""
    batch = MazeBotVectorEnv(num_envs, seed=seed, **kwargs)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        name = NAMES[int(rng.integers(4))]
        cmd, n = COMMANDS[name]
        batch.run_commands(np.arange(num_envs), np.tile(cmd, (num_envs, 1)), n)
    return batch


def cost_part(args) -> None:
    """Five agent steps of a right turn (a skill-length command) from the same states."""
    n = args.num_envs
    agent_steps = 5
    batch = warmed_batch(n, 0)
    copies = batch._copies
    states = [batch.get_state(i) for i in range(n)]
    fs = batch.frame_skip
    actions = np.tile([1.0, -1.0], (n, 1))
    ctrl = actions[0] * MAX_WHEEL_SPEED

    def restore():
        for i, s in enumerate(states):
            batch.set_state(i, s)

    def loop_substeps():
        for c in copies:
            c.data.ctrl[:] = ctrl
            for _ in range(agent_steps * fs):
                mujoco.mj_step(c.physics, c.data)

    def nstep_substeps():
        for c in copies:
            c.data.ctrl[:] = ctrl
            for _ in range(agent_steps):
                mujoco.mj_step(c.physics, c.data, nstep=fs)

    with_midphase = {}
    for c in copies:
        if c.maze not in with_midphase:
            with_midphase[c.maze] = copy.copy(c.physics)
            with_midphase[c.maze].opt.disableflags &= ~int(D.mjDSBL_MIDPHASE)

    def midphase_substeps():
        for c in copies:
            c.data.ctrl[:] = ctrl
            for _ in range(agent_steps):
                mujoco.mj_step(with_midphase[c.maze], c.data, nstep=fs)

    def sense():
        for c in copies:
            for _ in range(agent_steps):
                c.sense()

    def observation():
        for c in copies:
            for _ in range(agent_steps):
                c.observation()

    def goal():
        for c in copies:
            for _ in range(agent_steps):
                c.at_goal()

    def step_calls():
        for _ in range(agent_steps):
            batch.step(actions)

    def run_call():
        batch.run_commands(np.arange(n), actions, agent_steps)

    parts = {
        "substeps: mj_step, one Python call each": loop_substeps,
        "substeps: nstep, midphase on (before)": midphase_substeps,
        "substeps: mj_step(nstep=frame_skip)": nstep_substeps,
        "LIDAR: mj_kinematics + mj_sensorPos": sense,
        "observation (clip, scale)": observation,
        "goal test (tile of qpos)": goal,
        "MazeBotVectorEnv.step, whole": step_calls,
        "MazeBotVectorEnv.run_commands, whole": run_call,
    }
    times: dict[str, list[float]] = {k: [] for k in parts}
    for _ in range(args.rounds * 3):
        for name, fn in parts.items():
            restore()
            t0 = time.thread_time()  # CPU time: other jobs on the machine do not count
            fn()
            times[name].append((time.thread_time() - t0) / (n * agent_steps) * 1e6)
    med = {k: float(np.median(v)) for k, v in times.items()}
    total = med["MazeBotVectorEnv.step, whole"]
    rest = total - sum(med[k] for k in list(parts)[2:6])
    print(f"\n## 1. Cost of one agent step ({n} copies x {agent_steps} agent steps of a right "
          f"turn, frame_skip {fs} x {TIMESTEP} s; microseconds of CPU time per copy and agent "
          "step, median of interleaved rounds)")
    print(f"{'part':46s} {'us':>8s} {'share of step':>14s}")
    for name in parts:
        print(f"{name:46s} {med[name]:8.1f} {med[name] / total:14.1%}")
    print(f"{'rest of step (actions, masks, rewards, copies)':46s} {rest:8.1f} {rest / total:14.1%}")
    ratio = total / med["MazeBotVectorEnv.run_commands, whole"]
    physics = med["substeps: mj_step(nstep=frame_skip)"]
    print(f"run_commands vs step: x{ratio:.2f} per agent step; physics is "
          f"{physics / med['MazeBotVectorEnv.run_commands, whole']:.1%} of run_commands; midphase off: "
          f"x{med['substeps: nstep, midphase on (before)'] / physics:.2f} cheaper substeps")

    # inside mj_step: MuJoCo's own timers (one copy, the same workload)
    c = copies[0]
    m, d = c.physics, c.data
    batch.set_state(0, states[0])
    for t in d.timer:
        t.duration, t.number = 0.0, 0
    d.ctrl[:] = ctrl
    for _ in range(200):
        mujoco.mj_step(m, d, nstep=fs)
    timer = mujoco.mjtTimer
    step_us = d.timer[timer.mjTIMER_STEP].duration / max(d.timer[timer.mjTIMER_STEP].number, 1)
    print(f"inside one mj_step ({step_us * 1e6:.1f} us by MuJoCo's timer; a turn in place):")
    for label, key in (
        ("kinematics, inertia, actuation, velocity", None),
        ("collision (broad + narrow phase)", timer.mjTIMER_POS_COLLISION),
        ("constraint set-up", timer.mjTIMER_POS_MAKE),
        ("constraint solver", timer.mjTIMER_CONSTRAINT),
        ("integration (advance)", timer.mjTIMER_ADVANCE),
    ):
        if key is None:
            keys = (timer.mjTIMER_POS_KINEMATICS, timer.mjTIMER_POS_INERTIA,
                    timer.mjTIMER_ACTUATION, timer.mjTIMER_VELOCITY)
            us = sum(d.timer[k].duration / max(d.timer[k].number, 1) for k in keys)
        else:
            us = d.timer[key].duration / max(d.timer[key].number, 1)
        print(f"  {label:44s} {us * 1e6:8.2f} us {us / step_us:6.1%}")
    print(f"  contacts {d.ncon}, constraint rows {d.nefc} (wheels 2 contacts each, pyramidal "
          "friction; casters frictionless)")


# ----------------------------------------------------------------------- strategies
def strategy_part(args) -> None:
    n = args.num_envs
    threads = args.threads
    base = warmed_batch(n, 1)
    states = [base.get_state(i) for i in range(n)]
    base.close()
    rng = np.random.default_rng(3)
    names = [NAMES[int(k)] for k in rng.integers(4, size=n)]
    actions = np.array([COMMANDS[k][0] for k in names])
    lengths = np.array([COMMANDS[k][1] for k in names])
    slots = np.arange(n)
    batches = {s: MazeBotVectorEnv(n, seed=1, strategy=s, num_threads=threads)
               for s in ("loop", "threads", "rollout")}

    def restore(batch):
        for i, s in enumerate(states):
            batch.set_state(i, s)

    def ticked(batch):
        running = np.ones(n, dtype=bool)
        t = 0
        while running.any():
            batch.step(actions, running)
            t += 1
            running &= lengths > t

    cases = {f"step x skill length, {s}": (lambda b=b: ticked(b)) for s, b in batches.items()}
    cases.update({f"run_commands, {s}": (lambda b=b: b.run_commands(slots, actions, lengths))
                  for s, b in batches.items()})
    for fn in cases.values():  # warm-up (pools, rollout data)
        fn()
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    agent_steps = int(lengths.sum())
    for _ in range(args.rounds * 3):
        for name, fn in cases.items():
            for b in batches.values():
                restore(b)
            t0, c0 = time.perf_counter(), time.process_time()
            fn()
            wall[name].append((time.perf_counter() - t0) / agent_steps * 1e6)
            cpu[name].append((time.process_time() - c0) / agent_steps * 1e6)
    w = {k: float(np.median(v)) for k, v in wall.items()}
    c = {k: float(np.median(v)) for k, v in cpu.items()}
    ref = w["step x skill length, loop"]
    print(f"\n## 3. Strategies ({n} copies, one random skill each = {agent_steps} agent steps; "
          f"{threads} threads; cpus {os.cpu_count()}; microseconds per agent step, median of "
          "interleaved rounds: wall clock, and CPU time of all threads)")
    for name in cases:
        print(f"{name:36s} wall {w[name]:7.1f} us  x{ref / w[name]:.2f} vs ticking with loop   "
              f"cpu {c[name]:7.1f} us")
    for b in batches.values():
        b.close()
    print(f"parallel capacity now: two threads of pure mj_step ran x{parallel_capacity():.2f} "
          "faster than one (x2 on two idle cores; other jobs share this machine)")


def parallel_capacity(repeats: int = 5) -> float:
    """Median speed-up of two threads over one for the same mj_step work (GIL released)."""
    import threading

    m = copy.copy(MazeBotVectorEnv(1, seed=0)._copies[0].physics)
    datas = [mujoco.MjData(m) for _ in range(2)]
    for d in datas:
        d.ctrl[:] = [MAX_WHEEL_SPEED, -MAX_WHEEL_SPEED]

    def work(d):
        for _ in range(200):
            mujoco.mj_step(m, d, nstep=DEFAULT_FRAME_SKIP)

    ratios = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        work(datas[0])
        work(datas[1])
        one = time.perf_counter() - t0
        threads = [threading.Thread(target=work, args=(d,)) for d in datas]
        t0 = time.perf_counter()
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        ratios.append(one / (time.perf_counter() - t0))
    return float(np.median(ratios))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--starts", type=int, default=120, help="start poses of the accuracy check")
    parser.add_argument("--rounds", type=int, default=7, help="interleaved timing rounds")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--parts", default="1,2,3")
    args = parser.parse_args()
    print(f"# Maze-bot physics benchmark (mujoco {mujoco.__version__}, cpus {os.cpu_count()})")
    print(f"uptime at start: {uptime()}")
    parts = set(args.parts.split(","))
    if "1" in parts:
        cost_part(args)
    if "2" in parts:
        accuracy_part(args)
    if "3" in parts:
        strategy_part(args)
    print(f"\nuptime at end: {uptime()}")


if __name__ == "__main__":
    main()
