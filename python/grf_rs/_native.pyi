# Type stub of the Rust extension (crates/grf-py). Units are SI throughout: s, m, rad, rad/s,
# N m, N, kg. tests/python/test_stub.py checks that every public name of the built module is here
# with the same parameters, and nothing more.

from collections.abc import Callable, Mapping, Sequence
from os import PathLike
from typing import Any, final

import numpy as np
import numpy.typing as npt

_Path = str | PathLike[str]
_Array = npt.NDArray[np.float64]
_ArrayLike = npt.ArrayLike
_Columns = dict[str, _Array]
#: A trajectory dict (``{"kind": "sine" | "cubic" | "hold" | "sequence", ...}``, SI units).
_Trajectory = Mapping[str, Any]

__all__ = [
    "Robot",
    "ik",
    "hip_height",
    "joint_view",
    "momentum_view",
    "torque_to_grf",
    "torque_view",
    "effect_names",
    "effect_defaults",
    "simulate",
    "simulate_reference",
    "simulate_lifted",
    "simulation_plan",
    "trajectory_set",
    "TRAJECTORY_SETS",
    "SIM_COLUMNS",
    "REST_START",
    "read_log",
    "write_log",
    "log_columns",
    "Estimator",
    "Observer",
]

#: Phase of a sine that starts at rest at its top, rad.
REST_START: float
#: Columns `simulate` returns, in order.
SIM_COLUMNS: list[str]
#: Names of the trajectory sets: sine-grid, random, cubic, mix.
TRAJECTORY_SETS: list[str]

@final
class Robot:
    """A 2-DoF leg on a vertical guide; made with `load`, `seed`, `authors`, `from_toml`,
    `from_toml_str` or `from_urdf` (not constructed directly)."""

    @staticmethod
    def load(spec: str) -> Robot:
        """`default` | `seed` | `authors` | a `.toml` or `.urdf` path."""
    @staticmethod
    def seed() -> Robot: ...
    @staticmethod
    def authors() -> Robot: ...
    @staticmethod
    def from_toml(path: _Path) -> Robot: ...
    @staticmethod
    def from_toml_str(text: str) -> Robot: ...
    @staticmethod
    def from_urdf(path: _Path) -> Robot: ...
    def to_toml(self) -> str: ...
    def to_dict(self) -> dict[str, Any]:
        """Every field as nested dicts (the TOML schema, SI units)."""
    def save(self, path: _Path) -> None: ...
    def with_effects(self, effects: Mapping[str, float]) -> Robot: ...
    @property
    def name(self) -> str: ...
    @property
    def base_mass(self) -> float:
        """kg, without `extra_base_mass`."""
    @property
    def thigh_mass(self) -> float: ...
    @property
    def calf_mass(self) -> float: ...
    @property
    def total_mass(self) -> float: ...
    @property
    def weight(self) -> float:
        """N."""
    @property
    def l1(self) -> float: ...
    @property
    def l2(self) -> float: ...
    @property
    def foot_radius(self) -> float: ...
    @property
    def gravity(self) -> float: ...
    @property
    def kp(self) -> float:
        """N m/rad."""
    @property
    def kd(self) -> float:
        """N m s/rad."""
    @property
    def control_period(self) -> float: ...
    @property
    def torque_limit(self) -> tuple[float, float]: ...
    @property
    def height_range(self) -> tuple[float, float]: ...
    @property
    def effects(self) -> dict[str, float]: ...
    @property
    def active_effects(self) -> dict[str, float]: ...

@final
class Estimator:
    """The two-stage estimator of a `grf-mlp/1` file (stage 1, bridge or both)."""

    def __new__(cls, path: _Path, bridge: _Path | None = None) -> Estimator: ...
    def update(self, q1: float, q2: float, dq1: float, dq2: float, tau1: float,
               tau2: float) -> tuple[float, float, bool]:
        """One tick: `(stage1, bridged, valid)`, N."""
    def update_full(self, q1: float, q2: float, dq1: float, dq2: float, tau1: float,
                    tau2: float) -> dict[str, float | bool]: ...
    def reset(self) -> None: ...
    def estimate_log(self, data: _Path | Mapping[str, _ArrayLike] | _ArrayLike) -> _Columns: ...
    def stage1_rows(self, rows: _ArrayLike) -> _Array: ...
    def bridge_series(self, y: _ArrayLike) -> _Array: ...
    def set_isa(self, isa: str) -> None: ...
    @property
    def isa(self) -> str: ...
    @property
    def has_stage1(self) -> bool: ...
    @property
    def has_bridge(self) -> bool: ...
    @property
    def stage1_sizes(self) -> list[int]: ...
    @property
    def bridge_sizes(self) -> list[int]: ...
    @property
    def warmup_ticks(self) -> int: ...
    @property
    def metadata(self) -> dict[str, str]: ...

@final
class Observer:
    """`Observer("smo" | "momentum", robot, **gains)`."""

    def __new__(cls, kind: str, robot: Robot | str | Any, **gains: float) -> Observer: ...
    def update(self, q1: float, q2: float, dq1: float, dq2: float, tau1: float,
               tau2: float) -> tuple[float, float, bool]: ...
    def reset(self) -> None: ...
    def estimate_log(self, data: Mapping[str, _ArrayLike] | _ArrayLike) -> _Array: ...
    def external_torque(self) -> tuple[float, float]: ...
    @property
    def kind(self) -> str: ...
    @property
    def gains(self) -> dict[str, float]: ...

def effect_names() -> list[str]: ...
def effect_defaults() -> dict[str, float]: ...
def log_columns() -> list[str]: ...
def hip_height(robot: Robot, q1: _ArrayLike, q2: _ArrayLike) -> _Array: ...
def ik(robot: Robot, h: float | _ArrayLike) -> tuple[float, float] | tuple[_Array, _Array]: ...
def joint_view(robot: Robot, q1: _ArrayLike, q2: _ArrayLike, dq1: _ArrayLike,
               dq2: _ArrayLike, ddq1: _ArrayLike, ddq2: _ArrayLike, tau1: _ArrayLike,
               tau2: _ArrayLike) -> _Columns: ...
def momentum_view(robot: Robot, q1: _ArrayLike, q2: _ArrayLike, dq1: _ArrayLike,
                  dq2: _ArrayLike, ddq1: _ArrayLike, ddq2: _ArrayLike) -> _Array: ...
def torque_to_grf(robot: Robot, q1: _ArrayLike, q2: _ArrayLike, tau1: _ArrayLike,
                  tau2: _ArrayLike) -> _Columns: ...
def torque_view(robot: Robot, q1: _ArrayLike, q2: _ArrayLike, dq1: _ArrayLike, dq2: _ArrayLike,
                ddq1: _ArrayLike, ddq2: _ArrayLike, base_held: bool = True) -> _Columns: ...
def read_log(path: _Path, required: Sequence[str] | None = None,
             period: float | None = ...) -> _Columns: ...
def write_log(path: _Path, columns: Mapping[str, _ArrayLike], overwrite: bool = False) -> None: ...
def simulate(robot: Robot, trajectory: str | Sequence[_Trajectory], samples: int | None = None,
             seed: int = 0, effects: Mapping[str, float] | None = None,
             runs: tuple[int, int] | None = None, joint_margin: float = 0.0,
             progress: Callable[[int], object] | None = None,
             out: str | PathLike[str] | None = None, overwrite: bool = False) -> _Columns:
    """`runs=(start, stop)` simulates only those planned runs (the rows they have in the whole
    set); `progress(rows)` is called with the rows of the runs finished since its last call;
    `out` also writes the log there (format and existence checked before simulating)."""
def simulate_reference(robot: Robot, h_d: _ArrayLike, dh_d: _ArrayLike | None = None,
                       seed: int = 0, effects: Mapping[str, float] | None = None) -> _Columns: ...
def simulate_lifted(robot: Robot, q1_d: _ArrayLike, q2_d: _ArrayLike, dq1_d: _ArrayLike | None = None,
                    dq2_d: _ArrayLike | None = None, seed: int = 0,
                    effects: Mapping[str, float] | None = None) -> _Columns: ...
def simulation_plan(robot: Robot, trajectory: str | Sequence[_Trajectory],
                    samples: int | None = None, seed: int = 0,
                    effects: Mapping[str, float] | None = None,
                    joint_margin: float = 0.0) -> list[int]: ...
def trajectory_set(robot: Robot, name: str, samples: int, seed: int = 0,
                   joint_margin: float = 0.0) -> list[dict[str, Any]]: ...
