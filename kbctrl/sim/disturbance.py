"""Disturbances: water-current fields, measurement noise, and the set-up of a disturbed run.

A current field is uniform or a shear layer between two uniform currents::

    c(x, y) = c_a + (c_b - c_a) (1 + tanh((n . (x, y) - d) / w)) / 2

with n the layer's unit normal (a NED heading), d its offset from the origin
along n and w its width. The plant evaluates it at every RK4 stage's position.
The model takes the current as uniform at the vessel's position: its body-frame
rate is that of a current constant in the world. Across a shear layer this
leaves out the current's spatial gradient times the vessel's velocity (a term
of order m_A |c_b - c_a| U / w, noted here as the approximation it is).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from kbctrl.errors import ConfigError
from kbctrl.model.config import check_keys, number
from kbctrl.model.geometry import ssa

N_FIELD = 8  # a_n, a_e, b_n, b_e, normal_n, normal_e, offset, width


@dataclass(frozen=True)
class CurrentField:
    """A current in the world frame (m/s): uniform, or a shear layer from ``a_ne`` to ``b_ne``."""

    a_ne: tuple[float, float]
    b_ne: tuple[float, float]
    normal_deg: float = 90.0
    offset_m: float = 0.0
    width_m: float = 1.0

    @classmethod
    def uniform(cls, north: float, east: float) -> CurrentField:
        return cls((float(north), float(east)), (float(north), float(east)))

    @property
    def is_uniform(self) -> bool:
        return self.a_ne == self.b_ne

    def vector(self) -> np.ndarray:
        n = math.radians(self.normal_deg)
        return np.array([*self.a_ne, *self.b_ne, math.cos(n), math.sin(n), self.offset_m, self.width_m])

    def at(self, north_m, east_m) -> np.ndarray:
        """The current (north, east) at points, shape (..., 2)."""
        return np.asarray(field_expression(self.vector(), np.asarray(north_m, float), np.asarray(east_m, float)))

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "current") -> CurrentField:
        if not isinstance(data, dict):
            raise ConfigError(f"{where}: expected a mapping with 'kind', got {data!r}")
        kind = data.get("kind")
        if kind == "uniform":
            check_keys(data, where, required=("kind", "north", "east"))
            return cls.uniform(number(data["north"], f"{where}.north"), number(data["east"], f"{where}.east"))
        if kind == "shear":
            check_keys(data, where, required=("kind", "a", "b", "normal_deg", "offset_m", "width_m"))
            pair = []
            for key in ("a", "b"):
                v = data[key]
                if not isinstance(v, (list, tuple)) or len(v) != 2:
                    raise ConfigError(f"{where}.{key}: expected [north, east] in m/s, got {v!r}")
                pair.append((number(v[0], f"{where}.{key}[0]"), number(v[1], f"{where}.{key}[1]")))
            return cls(pair[0], pair[1], number(data["normal_deg"], f"{where}.normal_deg"),
                       number(data["offset_m"], f"{where}.offset_m"),
                       number(data["width_m"], f"{where}.width_m", positive=True))
        raise ConfigError(f"{where}: 'kind' must be 'uniform' or 'shear', got {kind!r}")


def field_expression(q, north, east):
    """c(x, y) for the field vector ``q`` (N_FIELD): numpy or CasADi alike."""
    lib = ca if isinstance(q, (ca.SX, ca.MX)) or isinstance(north, (ca.SX, ca.MX)) else np
    side = 0.5 * (1 + lib.tanh((q[4] * north + q[5] * east - q[6]) / q[7]))
    cn = q[0] + (q[2] - q[0]) * side
    ce = q[1] + (q[3] - q[1]) * side
    return ca.vertcat(cn, ce) if lib is ca else np.stack([cn, ce], axis=-1)


@dataclass
class Sensor:
    """Position fix, heading and yaw rate with white Gaussian noise (standard deviations)."""

    position_m: float
    heading_deg: float
    yaw_rate_deg_s: float
    rng: np.random.Generator

    @property
    def sigma(self) -> np.ndarray:
        return np.array([self.position_m, self.position_m, math.radians(self.heading_deg),
                         math.radians(self.yaw_rate_deg_s)])

    def measure(self, s: np.ndarray) -> np.ndarray:
        """y = (x, y, psi, r) + noise; psi wrapped to [-pi, pi)."""
        y = np.array([s[0], s[1], s[2], s[5]]) + self.sigma * self.rng.standard_normal(4)
        y[2] = ssa(y[2])
        return y
