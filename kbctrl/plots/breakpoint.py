"""The breaking-point optimiser's answer: its objective over x_br, the optimum and the rays."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from kbctrl.breakpoint.optimise import BreakpointResult
from kbctrl.plots.common import save, styled, subplots

_AXIS = {"yaw-moment": ("yaw moment M_yaw [mN m]", 1e3), "turn-radius": ("steady turning radius [m]", 1.0),
         "yaw-rate": ("steady yaw rate [deg/s]", 180 / np.pi)}


@styled
def plot_breakpoint(res: BreakpointResult, path: str | Path) -> Path:
    """The objective on the optimiser's grid against x_br / L_fin, the optimum and the best ray marked."""
    label, scale = _AXIS[res.objective]
    fig, ax = subplots(figsize=(7.5, 4.5))
    frac = 100 * np.asarray(res.grid_x_br_m) / res.l_fin_m
    ax.plot(frac, scale * np.asarray(res.grid_values), label=f"{res.objective} on the grid")
    ax.plot([100 * res.x_br_m / res.l_fin_m], [scale * res.value], "o", color="tab:red",
            label=f"optimum: {100 * res.x_br_m / res.l_fin_m:.1f} % L_fin")
    ax.plot([100 * res.best_ray_m / res.l_fin_m], [scale * res.best_ray_value], "s", mfc="none", color="k",
            label=f"best ray: {res.best_ray_index}")
    ax.axvspan(13, 20, color="0.9", zorder=0, label="the paper's 13-20 % L_fin")
    ax.set_xlabel("breaking point x_br / L_fin [%]")
    ax.set_ylabel(label)
    ax.set_title(f"theta_end = {np.degrees(res.theta_end_rad):.0f} deg, f = {res.f_hz:g} Hz, flow: {res.flow}")
    ax.legend(loc="best")
    return save(fig, path)
