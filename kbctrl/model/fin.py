"""Fin geometry: the trailing segment's angle, the actuator coupling and the ray positions.

The trailing segment's mid-height line (h_ref above the fin's base) is displaced
laterally by h_ref sin(theta_end,mean) at the tail, so (docs/model.md)

    tan(alpha) = h_ref sin(theta_end,mean) / x_br,

and the limit theta_end,mean <= theta_end,max couples the inputs:
x_br |tan alpha| <= h_ref sin(theta_end,max). The functions take floats, numpy
arrays or CasADi expressions alike.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from kbctrl.model.params import VesselParams


def alpha_from_theta_end(theta_end_rad, x_br_m, params: VesselParams):
    """Trailing-segment angle alpha (rad) for a last-ray mean deflection theta_end (rad)."""
    return ca.atan2(params.h_ref_m * ca.sin(theta_end_rad), x_br_m) if _symbolic(theta_end_rad, x_br_m) \
        else np.arctan2(params.h_ref_m * np.sin(theta_end_rad), x_br_m)


def theta_end_from_alpha(alpha_rad, x_br_m, params: VesselParams):
    """The last ray's mean deflection (rad) that gives alpha at x_br (NaN where beyond 90 deg)."""
    with np.errstate(invalid="ignore"):
        return np.arcsin(np.asarray(x_br_m) * np.tan(alpha_rad) / params.h_ref_m)


def alpha_max(x_br_m, params: VesselParams):
    """Largest |alpha| (rad) the actuator allows at x_br: atan(h_ref sin(theta_end,max) / x_br)."""
    return np.arctan2(params.coupling_limit_m, x_br_m)


def coupling_excess(x_br_m, alpha_rad, params: VesselParams):
    """x_br |tan alpha| - h_ref sin(theta_end,max): <= 0 where the input is feasible (m)."""
    return np.asarray(x_br_m) * np.abs(np.tan(alpha_rad)) - params.coupling_limit_m


def ray_positions(params: VesselParams) -> np.ndarray:
    """The breaking points the robot can realise: x_br = k L_fin / (n_rays - 1), k = 1 .. n_rays - 1 (m)."""
    return np.arange(1, params.n_rays) * params.ray_spacing_m


def _symbolic(*xs) -> bool:
    return any(isinstance(x, (ca.SX, ca.MX)) for x in xs)
