"""Robot parameters for close-the-loop: the robot file's values, and the ``grf_rs.Robot``.

The analysis needs a few parameters of the robot file in Python (masses for the stance mask,
PD gains to recover a reference, the effects); they are read from the ``grf_rs.Robot`` that
``leg_model::Robot::load`` resolved (``Robot.to_dict``: the Rust model's own fields, no second
parser of the file). The dynamics themselves are the Rust ones: :meth:`RobotParams.rs` gives
the same robot as a ``grf_rs.Robot``. Field names and units follow ``leg_model::Robot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import grf_rs

GRAVITY = 9.81

# The vocabulary of effects of the robot file and their defaults, from its one home
# (leg_model::effects, through grf_rs).
EFFECT_DEFAULTS: dict[str, float] = grf_rs.effect_defaults()


@dataclass
class LinkParams:
    """A rigid link: mass (kg), length (m), COM distance from the proximal joint (m), inertia
    about the COM (kg m^2)."""

    mass: float
    length: float
    com: float
    inertia: float


@dataclass
class RobotParams:
    """The parameters of the leg close-the-loop reads in Python (SI units)."""

    name: str
    base_mass: float
    thigh: LinkParams
    calf: LinkParams
    foot_radius: float
    hip_armature: float
    knee_armature: float
    gravity: float = GRAVITY
    control_period: float = 0.001
    kp: float = 70.0
    kd: float = 2.5
    torque_limit: float = 13.0
    # Joint limits (rad): (lower, upper) of hip and knee; a stop's torque is never in a log.
    hip_limits: tuple[float, float] = (-math.inf, math.inf)
    knee_limits: tuple[float, float] = (-math.inf, math.inf)
    # Foot-ground Coulomb friction coefficient (inf: a file without one never slips).
    foot_friction: float = math.inf
    effects: dict[str, float] = field(default_factory=lambda: dict(EFFECT_DEFAULTS))
    toml_text: str = ""

    def rs(self) -> Any:
        """The same robot as a ``grf_rs.Robot`` (built once from :attr:`toml_text`), for the Rust
        dynamics and simulator."""
        cached = self.__dict__.get("_rs")
        if cached is None:
            import grf_rs

            cached = grf_rs.Robot.from_toml_str(self.toml_text)
            self.__dict__["_rs"] = cached
        return cached

    @property
    def total_mass(self) -> float:
        """Mass moving on the guide including the extra base mass, kg."""
        return (
            self.base_mass
            + self.effects.get("extra_base_mass", 0.0)
            + self.thigh.mass
            + self.calf.mass
        )


def _link(d: dict[str, Any]) -> LinkParams:
    return LinkParams(
        mass=float(d["mass"]),
        length=float(d["length"]),
        com=float(d["com"]),
        inertia=float(d["inertia"]),
    )


def params_from_robot(robot: Any, toml_text: str | None = None) -> RobotParams:
    """The parameters of a ``grf_rs.Robot`` (its fields through ``Robot.to_dict``);
    ``toml_text`` (default ``robot.to_toml()``) is kept as :attr:`RobotParams.toml_text`."""
    d = robot.to_dict()
    hip, knee = d["hip"], d["knee"]
    effects = dict(EFFECT_DEFAULTS)
    for k, v in (d.get("effects") or {}).items():
        effects[k] = float(v)
    p = RobotParams(
        name=str(d["name"]),
        base_mass=float(d["base_mass"]),
        thigh=_link(d["thigh"]),
        calf=_link(d["calf"]),
        foot_radius=float(d["foot_radius"]),
        hip_armature=float(hip["rotor_inertia"]) * float(hip["gear_ratio"]) ** 2,
        knee_armature=float(knee["rotor_inertia"]) * float(knee["gear_ratio"]) ** 2,
        gravity=float(d["gravity"]),
        control_period=float(d["control_period"]),
        kp=float(d["gains"]["kp"]),
        kd=float(d["gains"]["kd"]),
        torque_limit=float(hip["torque_limit"]),
        hip_limits=(float(hip["lower"]), float(hip["upper"])),
        knee_limits=(float(knee["lower"]), float(knee["upper"])),
        foot_friction=float(d["foot_friction"]),
        effects=effects,
        toml_text=robot.to_toml() if toml_text is None else toml_text,
    )
    p.__dict__["_rs"] = robot
    return p


def params_from_toml(text: str) -> RobotParams:
    """Robot TOML text (the ``leg_model::Robot`` schema, parsed and checked by Rust) as
    :class:`RobotParams`; ValueError naming the field otherwise."""
    import grf_rs

    try:
        robot = grf_rs.Robot.from_toml_str(text)
    except ValueError as exc:
        raise ValueError(f"robot TOML: {exc}") from exc
    return params_from_robot(robot, text)


def load_params(spec: str) -> RobotParams:
    """Load a robot with ``grf_rs.Robot.load``: ``default`` | ``seed`` | ``authors`` | a
    ``.toml`` or ``.urdf`` path (ValueError naming the problem otherwise)."""
    import grf_rs

    try:
        robot = grf_rs.Robot.load(spec)
    except (ValueError, OSError) as exc:
        raise ValueError(f"robot {spec!r}: {exc}") from exc
    return params_from_robot(robot)
