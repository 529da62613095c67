"""Plane geometry on NED paths: angle wrapping, cross-track error, circle fits."""
from __future__ import annotations

import numpy as np


def ssa(angle_rad):
    """Smallest signed angle: wrap to [-pi, pi) (Fossen's ``ssa``); a float for a scalar."""
    wrapped = (np.asarray(angle_rad, dtype=float) + np.pi) % (2 * np.pi) - np.pi
    return float(wrapped) if wrapped.ndim == 0 else wrapped


def cross_track(p0_n, p0_e, t_n, t_e, north, east):
    """Signed distance of (north, east) from the line through p0 along the unit vector t, + to its right.

    Plain arithmetic, so the same line serves numpy arrays and CasADi symbols (the MPC's cost).
    """
    return -(north - p0_n) * t_e + (east - p0_e) * t_n


def fit_circle(north_m: np.ndarray, east_m: np.ndarray) -> tuple[float, float, float]:
    """Least-squares circle through path points (Kasa's algebraic fit): centre (N, E) and radius in m."""
    x = np.asarray(north_m, dtype=float)
    y = np.asarray(east_m, dtype=float)
    A = np.column_stack([x, y, np.ones_like(x)])
    b = x ** 2 + y ** 2
    (c0, c1, c2), *_ = np.linalg.lstsq(A, b, rcond=None)
    xc, yc = c0 / 2, c1 / 2
    return float(xc), float(yc), float(np.sqrt(c2 + xc ** 2 + yc ** 2))
