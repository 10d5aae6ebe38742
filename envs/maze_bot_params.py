"""Parameters of the ``asa/MazeBot-v0`` env suite :mod:`asa_plugin.envs.maze_bot_suite` (with the
MuJoCo env behind it), which re-exports every name defined here; this module imports only
pydantic (:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from asa_plugin.spec.types import ParamsBase

#: names the suite's ``skills`` parameter accepts
SkillName = Literal["forward", "backward", "turn_left", "turn_right"]
DEFAULT_SKILLS: tuple[str, ...] = ("forward", "turn_left")


class MazeBotSuiteParams(ParamsBase):
    """Parameters of the ``asa/MazeBot-v0`` env suite."""

    lidar_rays: int = Field(16, ge=1, description="number of horizontal LIDAR rays")
    robot: Literal["wheels", "planar"] = Field(
        "planar", description="the simulated robot: 'planar' (slide/slide/hinge joints moved "
        "by the original Maze-bot's kinematics, contacts with walls only, 4 x 0.05 s substeps "
        "per agent step) or 'wheels' (two wheel servos, wheel-floor contacts, 20 x 0.01 s "
        "substeps: the model of the results before the planar robot, ~5x dearer per agent "
        "step). planar is the default because it follows the original's kinematics more "
        "closely: exactly in free space, to 0.003 tile on average at walls, against 0.03 and "
        "0.12 tile for wheels (benchmarks/bench_maze_robot.txt)",
    )
    frame_skip: int | None = Field(
        None, ge=1, description="physics substeps per agent step (null: the robot's own, "
        "wheels 20, planar 4). wheels: 0.01 s substeps; its skills are calibrated for 20 "
        "(0.2 s agent steps) and other values change what they do (benchmarks/"
        "bench_maze_physics.txt). planar: the agent step's motion is fixed and split into this "
        "many substeps of 0.2 s / frame_skip"
    )
    skill_cap: int = Field(
        20, ge=1, description="maximum primitive steps of one skill execution in the hierarchy"
    )
    discrete_actions: bool = Field(
        False, description="MultiDiscrete([3, 3]) wheel commands {-1, 0, 1} instead of Box([-1, 1]^2)"
    )
    max_episode_steps: int | None = Field(
        None, ge=1, description="primitive-step time limit of the single env (None: no limit; "
        "the hierarchy's horizon ends episodes)"
    )
    penalty_per: Literal["low_level_step", "decision"] = Field(
        "decision", description="what the -0.05 time penalty is charged per: 'decision' (one "
        "high-level step, whatever its length; the env pays 0 per primitive step) or "
        "'low_level_step' (the flat env's reward, summed over a skill's primitive steps; "
        "'agent_step' is accepted as an alias)",
    )
    skills: list[SkillName] = Field(
        default_factory=lambda: list(DEFAULT_SKILLS), min_length=1,
        description="the agent's skill set in high-level action order, from forward, backward, "
        "turn_left, turn_right (default: the original experiment's [forward, turn_left])",
    )
    batch_strategy: str = Field(
        "loop", pattern="^(loop|threads|rollout)$",
        description="how MazeBotVectorEnv steps its copies: loop, threads or rollout "
        "(see benchmarks/bench_maze_bot.py and bench_maze_physics.py)",
    )

    @model_validator(mode="after")
    def _rollout_needs_wheels(self) -> MazeBotSuiteParams:
        if self.batch_strategy == "rollout" and self.robot != "wheels":
            raise ValueError(
                "batch_strategy 'rollout' needs robot: wheels (the planar robot sets its "
                "velocities before every substep, which mujoco.rollout cannot); use "
                "batch_strategy: loop or threads, or robot: wheels"
            )
        return self

    @field_validator("penalty_per", mode="before")
    @classmethod
    def _agent_step_alias(cls, value: Any) -> Any:
        return "low_level_step" if value == "agent_step" else value

    @field_validator("skills")
    @classmethod
    def _distinct_skills(cls, value: list[str]) -> list[str]:
        repeated = sorted({name for name in value if value.count(name) > 1})
        if repeated:
            raise ValueError(
                f"skills must be distinct, but {', '.join(repeated)} appears more than once"
            )
        return value
