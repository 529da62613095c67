"""Figures of a campaign (kbctrl.campaign): histograms, all paths on the course, sensitivities."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from kbctrl.campaign.runner import _resolve, is_success
from kbctrl.mpc.course import load_course
from kbctrl.plots.common import save, styled, subplots
from kbctrl.plots.mpc import plot_course

SUCCESS_COLOR, FAILURE_COLOR = "tab:blue", "tab:red"


def _split(records, success):
    ok = [r for r in records if "error" not in r]
    return [r for r in ok if is_success(r, success)], [r for r in ok if not is_success(r, success)]


def _hist(ax, groups, xlabel, bins=15):
    """Stacked histogram of (values, label, color) groups."""
    data = [(np.asarray(v, float), lab, c) for v, lab, c in groups if len(v)]
    if not data:
        ax.text(0.5, 0.5, "no runs", ha="center", va="center", transform=ax.transAxes)
    else:
        allv = np.concatenate([d[0] for d in data])
        edges = np.histogram_bin_edges(allv, bins=bins if np.ptp(allv) > 0 else 1)
        ax.hist([d[0] for d in data], bins=edges, stacked=True, label=[f"{d[1]} ({len(d[0])})" for d in data],
                color=[d[2] for d in data])
        ax.legend(loc="best")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("runs [-]")


@styled
def plot_histograms(spec, records, path: str | Path) -> Path:
    good, bad = _split(records, spec.success)
    fig, axes = subplots(2, 2, figsize=(11, 8))
    _hist(axes[0, 0], [([r["cte_rms_m"] for r in good], "success", SUCCESS_COLOR),
                       ([r["cte_rms_m"] for r in bad], "failure", FAILURE_COLOR)], "cross-track RMS [m]")
    _hist(axes[0, 1], [([r["time_s"] for r in good], "success", SUCCESS_COLOR)], "time to finish [s]")
    _hist(axes[1, 0], [([r["energy_j"] for r in good], "success", SUCCESS_COLOR)], "energy to finish [J]")
    ok = good + bad
    _hist(axes[1, 1], [([r["solve_ms"]["median"] for r in ok], "run median", "tab:green"),
                       ([r["solve_ms"]["p99"] for r in ok], "run p99", "tab:orange")], "MPC step time [ms]")
    fig.suptitle(f"campaign {spec.name}: {len(good)}/{len(records)} successful runs")
    return save(fig, path)


@styled
def plot_paths(spec, records, path: str | Path) -> Path:

    good, bad = _split(records, spec.success)
    fig, ax = subplots(figsize=(7, 7))
    course = load_course(_resolve(spec.course))
    radius = spec.raw.get("acceptance_radius_m")
    if isinstance(radius, (int, float)):   # the spec's own circles (a constant) in place of the file's
        course = course.with_acceptance_radius(radius)
    plot_course(ax, course)
    for group, color, label in ((good, SUCCESS_COLOR, "successful run"), (bad, FAILURE_COLOR, "failed run")):
        for k, r in enumerate(group):
            p = r.get("path") or {}
            ax.plot(p.get("y_m", []), p.get("x_m", []), color=color, lw=0.8, alpha=0.5,
                    label=f"{label}s ({len(group)})" if k == 0 else None)
    _current_arrow(ax, records)
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"campaign {spec.name}: all paths")
    ax.legend(loc="best")
    return save(fig, path)


def _unit(name: str) -> str:
    """The unit of a drawn value, from its spec name."""
    if name.startswith("current.") or name.startswith("current["):
        return "m/s"
    if name.startswith("plant_scale."):
        return "factor, -"
    units = (("_m_s", "m/s"), ("_deg_s", "deg/s"), ("_m", "m"), ("_s", "s"), ("_deg", "deg"), ("_hz", "Hz"))
    for suffix, unit in units:
        if name.split("[")[0].endswith(suffix):
            return unit
    return "-"


def _current_arrow(ax, records) -> None:
    """The runs' mean uniform current as an arrow at the lower left (length 10 m per m/s)."""
    cur = [(r.get("scenario") or {}).get("current") for r in records]
    ne = [(c["north"], c["east"]) for c in cur if isinstance(c, dict) and c.get("kind") == "uniform"]
    if not ne:
        return
    n, e = np.mean(ne, axis=0)
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    ax.annotate("", xy=(x0 + 0.08 * (x1 - x0) + 10 * e, y0 + 0.08 * (y1 - y0) + 10 * n),
                xytext=(x0 + 0.08 * (x1 - x0), y0 + 0.08 * (y1 - y0)),
                arrowprops=dict(arrowstyle="->", color="tab:purple", lw=2))
    ax.plot([], [], color="tab:purple", lw=2, label=f"mean current {np.hypot(n, e):.3f} m/s (arrow: 10 m per m/s)")


@styled
def plot_sensitivity(spec, records, path: str | Path) -> Path | None:
    """Cross-track RMS against each drawn number (the spec's distributions), one panel each."""
    ok = [r for r in records if "error" not in r]
    names = sorted({k for r in ok for k, v in r.get("drawn", {}).items()
                    if isinstance(v, (int, float)) and not isinstance(v, bool)})
    if not names:
        return None
    n = min(len(names), 6)
    fig, axes = subplots(1, n, figsize=(max(5.5, 4.2 * n), 4.2), squeeze=False)

    for ax, name in zip(axes[0], names[:n]):
        ax.tick_params(axis="x", labelrotation=30)
        for finished, color, label in ((True, SUCCESS_COLOR, "success"), (False, FAILURE_COLOR, "failure")):
            pts = [(r["drawn"][name], r["cte_rms_m"]) for r in ok
                   if name in r.get("drawn", {}) and is_success(r, spec.success) == finished]
            if pts:
                x, y = np.array(pts).T
                ax.plot(x, y, "o", color=color, ms=4, label=label)
        ax.set_xlabel(f"{name} (drawn) [{_unit(name)}]")
        ax.set_ylabel("cross-track RMS [m]")
        ax.legend(loc="best")
    fig.suptitle(f"{spec.name}: cross-track RMS against the drawn values")
    return save(fig, path)


@styled
def plot_breakpoint_sweep(spec, records, path: str | Path) -> Path:
    """Optimal x_br (and the best ray) and the objective against theta_end: a column per speed, a line per f."""
    ok = [r for r in records if "error" not in r]
    speeds = list(dict.fromkeys(str(t.payload["speed_m_s"]) for t in spec.tasks))
    fs = sorted({t.payload["f_hz"] for t in spec.tasks})
    fig, axes = subplots(2, len(speeds), figsize=(4.5 * len(speeds), 7.5), sharex=True, squeeze=False)
    unit = ok[0]["unit"] if ok else ""
    objective = ok[0]["objective"] if ok else spec.tasks[0].payload["objective"]
    for j, speed in enumerate(speeds):
        for f in fs:
            rs = sorted((r for r in ok if r["f_hz"] == f and str(r["speed_m_s"]) == speed),
                        key=lambda r: r["theta_end_deg"])
            th = [r["theta_end_deg"] for r in rs]
            line, = axes[0, j].plot(th, [100 * r["xbr_opt_frac"] for r in rs], "o-", label=f"f = {f:g} Hz")
            axes[0, j].plot(th, [100 * r["best_ray_frac"] for r in rs], "x:", color=line.get_color(),
                            label=f"best ray, f = {f:g} Hz")
            axes[1, j].plot(th, [r["value"] for r in rs], "o-", color=line.get_color(), label=f"f = {f:g} Hz")
        where = speed if speed in ("hover", "cruise") else f"u = {speed} m/s"
        axes[0, j].set_title(f"flow: {where}")
        axes[0, j].set_ylabel("optimal x_br / L_fin [%]")
        axes[1, j].set_ylabel(f"{objective} at the optimum [{unit}]")
        axes[1, j].set_xlabel("theta_end,mean [deg]")
        for ax in axes[:, j]:
            ax.legend(loc="best")
    fig.suptitle(f"breaking-point sweep {spec.name}")
    return save(fig, path)


@styled
def plot_campaign(spec, records, out_dir: str | Path) -> list[Path]:
    """Every figure of the campaign into ``out_dir``; returns their paths."""
    out = Path(out_dir)
    if spec.kind == "breakpoint":
        return [plot_breakpoint_sweep(spec, records, out / "breakpoint_sweep.png")]
    paths = [plot_histograms(spec, records, out / "histograms.png"), plot_paths(spec, records, out / "paths.png")]
    sens = plot_sensitivity(spec, records, out / "sensitivity.png")
    return paths + ([sens] if sens else [])
