"""Robot parameters for close-the-loop: the robot file's values, and the ``grf_rs.Robot``.

The analysis needs a few parameters of the robot file in Python (masses for the stance mask,
PD gains to recover a reference, the effects); they are read from the robot's TOML text
(``grf_rs.Robot.load(spec).to_toml()``, or the file itself). The dynamics themselves are the
Rust ones: :meth:`RobotParams.rs` gives the same robot as a ``grf_rs.Robot``. Field names and
units follow ``leg_model::Robot``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import grf_rs
import tomllib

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


def params_from_toml(text: str) -> RobotParams:
    """Parse a robot TOML text (the ``leg_model::Robot`` schema) into :class:`RobotParams`."""
    try:
        d = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"robot TOML: {exc}") from exc
    try:
        hip, knee = d["hip"], d["knee"]
        effects = dict(EFFECT_DEFAULTS)
        for k, v in (d.get("effects") or {}).items():
            effects[k] = float(v)
        return RobotParams(
            name=str(d.get("name", "robot")),
            base_mass=float(d["base_mass"]),
            thigh=_link(d["thigh"]),
            calf=_link(d["calf"]),
            foot_radius=float(d["foot_radius"]),
            hip_armature=float(hip["rotor_inertia"]) * float(hip["gear_ratio"]) ** 2,
            knee_armature=float(knee["rotor_inertia"]) * float(knee["gear_ratio"]) ** 2,
            gravity=float(d.get("gravity", GRAVITY)),
            control_period=float(d.get("control_period", 0.001)),
            kp=float(d.get("gains", {}).get("kp", 70.0)),
            kd=float(d.get("gains", {}).get("kd", 2.5)),
            torque_limit=float(hip.get("torque_limit", 13.0)),
            hip_limits=(float(hip.get("lower", -math.inf)), float(hip.get("upper", math.inf))),
            knee_limits=(float(knee.get("lower", -math.inf)), float(knee.get("upper", math.inf))),
            foot_friction=float(d.get("foot_friction", math.inf)),
            effects=effects,
            toml_text=text,
        )
    except KeyError as exc:
        raise ValueError(f"robot TOML: missing field {exc}") from exc


def load_params(spec: str) -> RobotParams:
    """Load a robot with ``grf_rs.Robot.load``: ``default`` | ``seed`` | ``authors`` | a
    ``.toml`` or ``.urdf`` path (ValueError naming the problem otherwise)."""
    import grf_rs

    try:
        robot = grf_rs.Robot.load(spec)
    except (ValueError, OSError) as exc:
        raise ValueError(f"robot {spec!r}: {exc}") from exc
    p = params_from_toml(robot.to_toml())
    p.__dict__["_rs"] = robot
    return p
