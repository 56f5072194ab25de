"""The environment's options, validated in one place.

Every option can be given at construction; the per-episode knobs (``EPISODE_OPTIONS``) can also be
given to ``reset(options=...)``. Bad values raise ``ValueError`` naming the option, the value and what
is allowed. Nothing is clamped silently.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal, get_args

ENV_ID = "DualArmPegInHole-v0"  # the gymnasium id (envs/__init__.py registers it)

ActionSpace = Literal["joint_position", "cartesian_impedance", "variable_impedance"]
ACTION_SPACES = get_args(ActionSpace)
ControllerProfile = Literal["sim", "real_safe"]
CONTROLLER_PROFILES = get_args(ControllerProfile)
CartesianOrientation = Literal["action", "fixed"]
CARTESIAN_ORIENTATIONS = get_args(CartesianOrientation)
JointTarget = Literal["absolute", "delta"]
JOINT_TARGETS = get_args(JointTarget)

CLEARANCE_MM_MAX = 10.0
INITIAL_OFFSET_MAX = 1.0
PEG_OFFSET_MM_MAX = 50.0
PRESS_PENALTY_MAX = 10.0
DISTURBANCE_N_MAX = 1000.0

# Options that reset(options=...) accepts; the rest fix the scene and need a new env.
EPISODE_OPTIONS = ("disturbance_n", "peg_offset_mm", "controller_profile", "record", "initial_offset")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Options of ``DualArmPegInHole-v0``.

    action_space: ``joint_position`` | ``cartesian_impedance`` | ``variable_impedance``.
    clearance_mm: hole diameter minus peg diameter, mm, in (0, 10].
    initial_offset: start-pose noise, a fraction of each joint's initial value (0.10 = the paper's +-10%).
    disturbance_n: magnitude (N) of the external force on the peg during steps [10, 40); 0 = none.
    peg_offset_mm: lateral offset (mm) of the peg from its end-effector axis, random direction; 0 = none.
    controller_profile: ``sim`` (240 Hz physics) | ``real_safe`` (1 kHz physics, Panda safety limits).
    terminate_on_success: end the episode at the first success (episode length = time to insert).
    record: record the episode (``env.unwrapped.recording()`` after it).
    cartesian_orientation: ``action`` (the paper: the policy commands the end-effector rotation too) |
        ``fixed`` (an easier, non-paper setting for Cartesian spaces: each arm's controller holds its
        end-effector pointing at the other arm's base, and the policy commands position only).
    physical_reward: the reward needs the step's deepest contact to be shallower than the physical bound too
        (``PegInHoleTask.max_physical_penetration_m``: half the clearance), so that pressing into the wall while
        inserted earns nothing; ``compute_reward`` then reads ``info["penetration_mm"]`` (HER must keep each
        transition's info). Off: the paper's reward, on the pose alone.
    press_penalty: with ``physical_reward``, the reward of an inserted step whose deepest contact reached the
        physical bound is ``-press_penalty`` instead of 0.0 (0 = none; at most 10): a press costs more than the
        one step it did not earn.
    joint_target: for ``joint_position``: ``absolute`` (the paper: the action is the desired joint
        configuration, ``q_home + 1.0 rad * a``) | ``delta`` (a change of the current one, ``q + 0.05 rad * a``;
        not the paper's). Ignored by the Cartesian spaces.
    """

    action_space: str = "joint_position"
    clearance_mm: float = 2.0
    initial_offset: float = 0.10
    disturbance_n: float = 0.0
    peg_offset_mm: float = 0.0
    controller_profile: str = "sim"
    terminate_on_success: bool = True
    record: bool = False
    cartesian_orientation: str = "action"
    joint_target: str = "absolute"
    physical_reward: bool = False
    press_penalty: float = 0.0

    def __post_init__(self) -> None:
        _check_choice("action_space", self.action_space, ACTION_SPACES)
        _check_choice("controller_profile", self.controller_profile, CONTROLLER_PROFILES)
        _check_range("clearance_mm", self.clearance_mm, 0.0, CLEARANCE_MM_MAX, low_open=True)
        _check_range("initial_offset", self.initial_offset, 0.0, INITIAL_OFFSET_MAX)
        _check_range("disturbance_n", self.disturbance_n, 0.0, DISTURBANCE_N_MAX)
        _check_range("peg_offset_mm", self.peg_offset_mm, 0.0, PEG_OFFSET_MM_MAX)
        _check_bool("terminate_on_success", self.terminate_on_success)
        _check_bool("record", self.record)
        _check_bool("physical_reward", self.physical_reward)
        _check_range("press_penalty", self.press_penalty, 0.0, PRESS_PENALTY_MAX)
        if self.press_penalty > 0 and not self.physical_reward:
            raise ValueError(f"press_penalty={self.press_penalty:g} needs physical_reward=True (a press is an inserted "
                             "step whose contact reached the physical bound; got False)")
        _check_choice("cartesian_orientation", self.cartesian_orientation, CARTESIAN_ORIENTATIONS)
        _check_choice("joint_target", self.joint_target, JOINT_TARGETS)
        if self.cartesian_orientation == "fixed" and self.action_space == "joint_position":
            raise ValueError(
                "cartesian_orientation='fixed' needs action_space 'cartesian_impedance' or 'variable_impedance' "
                "(got action_space 'joint_position')"
            )
        # Store plain floats so that configs compare and serialise the same whatever number type came in.
        for name in ("clearance_mm", "initial_offset", "disturbance_n", "peg_offset_mm", "press_penalty"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def with_episode_options(self, options: dict[str, Any] | None) -> EnvConfig:
        """A copy with the per-episode options of ``reset(options=...)`` applied (validated)."""
        if not options:
            return self
        unknown = sorted(set(options) - set(EPISODE_OPTIONS))
        if unknown:
            raise ValueError(
                f"reset option(s) {unknown} not allowed; allowed: {list(EPISODE_OPTIONS)} "
                "(the others fix the scene: make a new env)"
            )
        return dataclasses.replace(self, **options)

    @classmethod
    def from_kwargs(cls, **kwargs: Any) -> EnvConfig:
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(kwargs) - fields)
        if unknown:
            raise ValueError(f"unknown option(s) {unknown}; allowed: {sorted(fields)}")
        return cls(**kwargs)


def _check_choice(name: str, value: Any, allowed: tuple[str, ...]) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name} must be one of {list(allowed)} (got {value!r})")


def _check_bool(name: str, value: Any) -> None:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false (got {value!r})")


def _check_range(name: str, value: Any, low: float, high: float, low_open: bool = False) -> None:
    lower = f"> {low:g}" if low_open else f">= {low:g}"
    rule = f"{name} must be a number {lower} and <= {high:g}"
    # bool is an int subclass: True is not a clearance.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{rule} (got {value!r})")
    v = float(value)
    if not math.isfinite(v) or v > high or v < low or (low_open and v == low):
        raise ValueError(f"{rule} (got {value!r})")
