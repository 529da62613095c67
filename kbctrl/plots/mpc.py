"""Figures of a course run (kbctrl.mpc.mission.MissionResult)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.patches import Circle

from kbctrl.model.fin import alpha_max
from kbctrl.model.geometry import ssa
from kbctrl.plots.common import save, styled, subplots


@styled
def plot_course(ax, course, label_waypoints: bool = True) -> None:
    """The course on NED axes (east horizontal): legs, waypoints and their acceptance circles."""
    pts = course.polyline()
    ax.plot(pts[:, 1], pts[:, 0], color="0.6", ls="--", lw=1, label="course")
    for i, ((x, y), r) in enumerate(zip(course.waypoints_m, course.radii_m)):
        ax.add_patch(Circle((y, x), r, fill=False, color="tab:green", lw=1,
                                label="acceptance circle" if i == 0 else None))
        if label_waypoints:
            ax.annotate(str(i + 1), (y, x), textcoords="offset points", xytext=(4, 4), fontsize=8, color="tab:green")
    ax.plot(pts[0, 1], pts[0, 0], "k^", ms=7, label="start")


@styled
def plot_path(res, path: str | Path) -> Path:
    fig, ax = subplots(figsize=(7, 7))
    plot_course(ax, res.course)
    for k, plan in enumerate(res.plans):
        # Each plan over ground (dashed; the later ones are replans), its backing stretches in red.
        g = plan.ground_samples(0.05)
        first = k == 0
        ax.plot(g.y_m, g.x_m, color="tab:orange" if first else "0.55", ls="--", lw=1.2 if first else 0.8,
                label="planned path" if first else ("replans" if k == 1 else None))
        back = np.where(g.direction < 0, 1.0, np.nan)
        ax.plot(g.y_m * back, g.x_m * back, color="tab:red", lw=2.5 if first else 1.2, alpha=0.6,
                label="planned backing" if first and np.any(g.direction < 0) else None)
        if first and plan.pass_offsets_m is not None:
            # Where the first plan passes each waypoint, off its centre within the circle.
            pp = plan.pass_points_m
            ax.plot(pp[:, 1], pp[:, 0], "x", color="tab:orange", ms=6, mew=1.5, label="planned pass")
    tr = res.trajectory.states
    ax.plot(tr[:, 1], tr[:, 0], color="tab:blue", lw=1.5, label=f"vessel ({res.solver}, {_models(res)})")
    if res.plans:
        # Where the vessel itself swam backwards (surge through the water below zero).
        rev = np.where(tr[:, 3] < 0, 1.0, np.nan)
        ax.plot(tr[:, 1] * rev, tr[:, 0] * rev, color="tab:purple", lw=2.5, label="sailed backing")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    s = res.summary()
    planned = f" (planned {s['planned_time_s']:.1f} s)" if s.get("planned_time_s") is not None else ""
    ax.set_title(f"{res.course.name}: {s['waypoints_reached']}/{s['waypoints_total']} waypoints in "
                 f"{s['time_s']:.1f} s{planned}, cross-track RMS {s['cte_rms_m']:.2f} m")
    ax.legend(loc="best")
    return save(fig, path)


def _models(res) -> str:
    """The fidelities in a label: 'coupled', or 'paper MPC, coupled plant' when they differ."""
    if res.fidelity == res.plant_fidelity:
        return f"{res.fidelity} fidelity"
    return f"{res.fidelity} MPC, {res.plant_fidelity} plant"


@styled
def plot_states(res, path: str | Path) -> Path:
    tr = res.trajectory
    fig, axes = subplots(4, 1, figsize=(9, 9), sharex=True)
    axes[0].plot(tr.t_s, tr.states[:, 3], label="surge u")
    axes[0].plot(tr.t_s, tr.states[:, 4], label="sway v")
    if res.settings.guidance == "plan":
        axes[0].axhline(res.settings.plan_speed_m_s, color="0.5", ls=":", label="plan speed (forwards)")
    else:
        axes[0].axhline(res.settings.u_ref_m_s, color="0.5", ls=":", label="u_ref")
    axes[0].set_ylabel("velocity [m/s]")
    axes[1].plot(tr.t_s, np.degrees(tr.states[:, 5]), label="yaw rate r")
    axes[1].set_ylabel("yaw rate [deg/s]")
    axes[2].plot(tr.t_s, np.degrees(ssa(tr.states[:, 2])), label="heading psi")
    axes[2].set_ylabel("heading [deg]")
    axes[3].plot(res.log_t_s, res.log_cte_m, label="cross-track error")
    axes[3].set_ylabel("cross-track [m]")
    axes[3].set_xlabel("time t [s]")
    for ax in axes:
        ax.legend(loc="upper right")
    return save(fig, path)


@styled
def plot_inputs(res, path: str | Path) -> Path:
    s = res.settings
    t, a = res.log_t_s, res.log_inputs
    fig, axes = subplots(3, 1, figsize=(9, 8), sharex=True)
    axes[0].step(t, a[:, 0], where="post", label="f")
    for lim in (s.f_min_hz, s.f_max_hz):
        axes[0].axhline(lim, color="tab:red", ls=":", label="limits" if lim == s.f_min_hz else None)
    axes[0].set_ylabel("wave frequency f [Hz]")
    axes[1].step(t, 1e3 * a[:, 1], where="post", label="x_br")
    axes[1].set_ylabel("breaking point x_br [mm]")
    axes[2].step(t, np.degrees(a[:, 2]), where="post", label="alpha")
    bound = np.degrees(np.minimum(alpha_max(a[:, 1], res.params), math.radians(s.alpha_max_deg)))
    axes[2].plot(t, bound, color="tab:red", ls=":", label="coupling limit at x_br")
    axes[2].plot(t, -bound, color="tab:red", ls=":")
    axes[2].set_ylabel("trailing angle alpha [deg]")
    axes[2].set_xlabel("time t [s]")
    for ax in axes:
        ax.legend(loc="upper right")
    return save(fig, path)


@styled
def plot_solve_times(res, path: str | Path) -> Path:
    fig, axes = subplots(1, 2, figsize=(10, 4))
    ms = 1e3 * res.log_solve_s
    axes[0].plot(res.log_t_s, ms, ".", ms=3, label="MPC step")
    bad = ~res.log_ok
    if bad.any():
        axes[0].plot(res.log_t_s[bad], ms[bad], "rx", label="solver failure")
    axes[0].set_xlabel("time t [s]")
    axes[0].set_ylabel("step time [ms]")
    axes[1].hist(ms, bins=40, label=f"median {np.median(ms):.2f} ms, p99 {np.percentile(ms, 99):.2f} ms")
    axes[1].set_xlabel("step time [ms]")
    axes[1].set_ylabel("steps [-]")
    for ax in axes:
        ax.legend(loc="best")
    fig.suptitle(f"MPC step times ({res.solver}, {_models(res)})")
    return save(fig, path)


@styled
def plot_mission(res, out_dir: str | Path) -> list[Path]:
    out = Path(out_dir)
    return [plot_path(res, out / "path.png"), plot_states(res, out / "states.png"),
            plot_inputs(res, out / "inputs.png"), plot_solve_times(res, out / "solve_times.png")]
