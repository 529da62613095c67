"""Figures of a fit: measured against predicted paths and headings, residuals, the parameters' intervals."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from kbctrl.identify.fit import Identification
from kbctrl.model.geometry import ssa
from kbctrl.plots.common import save, styled, subplots


def _split_at(t: np.ndarray, y: np.ndarray, starts: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The predicted samples cut at the intervals' starts (each interval is a separate prediction)."""
    cuts = np.searchsorted(t, starts)
    pieces = []
    for a, b in zip(cuts, np.r_[cuts[1:], len(t)]):
        pieces.append((t[a:b], y[a:b]))
    return pieces


@styled
def plot_paths(result: Identification, path: str | Path) -> Path:
    """Each log's measured path and the fit's predictions, interval by interval, on NED axes."""
    n = max(len(result.predictions), 1)
    fig, axes = subplots(1, n, figsize=(5.5 * n, 5.5), squeeze=False)
    for ax, pred in zip(axes[0], result.predictions):
        ax.plot(pred["y"][:, 1], pred["y"][:, 0], ".", ms=2, color="0.6", label="measured")
        for k, (_, piece) in enumerate(_split_at(pred["t_s"], pred["y_hat"], pred["interval_starts_s"])):
            ax.plot(piece[:, 1], piece[:, 0], color="tab:blue", lw=1, label="predicted" if k == 0 else None)
        ax.set_xlabel("east y [m]")
        ax.set_ylabel("north x [m]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_title(pred["name"])
        ax.legend(loc="best")
    return save(fig, path)


@styled
def plot_headings(result: Identification, path: str | Path) -> Path:
    """Measured and predicted heading against time, one panel per log."""
    n = max(len(result.predictions), 1)
    fig, axes = subplots(n, 1, figsize=(10, 2.8 * n), squeeze=False)
    for ax, pred in zip(axes[:, 0], result.predictions):
        ax.plot(pred["t_s"], np.degrees(pred["y"][:, 2]), ".", ms=2, color="0.6", label="measured")
        for k, (t, piece) in enumerate(_split_at(pred["t_s"], pred["y_hat"], pred["interval_starts_s"])):
            ax.plot(t, np.degrees(piece[:, 2]), color="tab:blue", lw=1, label="predicted" if k == 0 else None)
        ax.set_ylabel("heading psi [deg]")
        ax.set_title(pred["name"])
        ax.legend(loc="best")
    axes[-1, 0].set_xlabel("time t [s]")
    return save(fig, path)


@styled
def plot_residuals(result: Identification, path: str | Path) -> Path:
    """Residuals of x, y and psi against time, every log, with the noise level (+-1 sigma) shaded."""
    fig, axes = subplots(3, 1, figsize=(10, 7), sharex=True)
    labels = (("x", "x residual [cm]", 100.0, "x_m"), ("y", "y residual [cm]", 100.0, "y_m"),
              ("psi", "psi residual [deg]", np.degrees(1.0), "psi_deg"))
    for pred in result.predictions:
        err = pred["y_hat"] - pred["y"]
        err[:, 2] = ssa(err[:, 2])
        for c, (ax, (_, _, scale, _)) in enumerate(zip(axes, labels)):
            ax.plot(pred["t_s"], err[:, c] * scale, lw=0.6, label=pred["name"])
    for ax, (_, ylabel, scale, key) in zip(axes, labels):
        sigma = result.noise.get(key)
        if sigma is not None:
            level = sigma * (scale if key != "psi_deg" else 1.0)
            ax.axhspan(-level, level, color="0.85", zorder=0, label="noise +-1 sigma")
        ax.set_ylabel(ylabel)
    axes[0].legend(loc="upper right", ncol=4)
    axes[-1].set_xlabel("time t [s]")
    return save(fig, path)


@styled
def plot_parameters(result: Identification, path: str | Path) -> Path:
    """Each fitted value and its 95 % interval, relative to its starting value."""
    fig, ax = subplots(figsize=(7, 1.2 + 0.6 * len(result.keys)))
    for i, k in enumerate(result.keys):
        ref = result.initial[k] if result.initial[k] else 1.0
        ci = result.ci95[k]
        value = result.values[k] / ref
        if ci is not None:
            ax.errorbar([value], [i], xerr=[[value - ci[0] / ref], [ci[1] / ref - value]], fmt="o",
                        color="tab:blue", capsize=4)
        else:
            ax.plot([value], [i], "x", color="tab:red", ms=8)
            ax.annotate("not identifiable", (value, i), textcoords="offset points", xytext=(8, -3), fontsize=8)
    ax.axvline(1.0, color="0.5", ls=":", label="starting value")
    ax.set_yticks(range(len(result.keys)))
    ax.set_yticklabels(result.keys)
    ax.set_xlabel("fitted / starting value (95 % interval)")
    ax.set_title(f"kbctrl.identify, {result.fidelity} fidelity")
    ax.legend(loc="best")
    return save(fig, path)


@styled
def plot_validation(validation: dict, path: str | Path) -> Path:
    """The validation logs' measured x, y, psi and their predictions ``horizon_s`` ahead."""
    fig, axes = subplots(3, 1, figsize=(10, 7), sharex=True)
    fp = validation["fit_percent"]
    for k, pred in enumerate(validation["predictions"]):
        for c, (ax, scale) in enumerate(zip(axes, (1.0, 1.0, np.degrees(1.0)))):
            ax.plot(pred["t_s"], pred["y"][:, c] * scale, ".", ms=2, color="0.6",
                    label="measured" if k == 0 else None)
            ax.plot(pred["t_s"], pred["y_hat"][:, c] * scale, lw=1, color=f"C{k}", label=f"{pred['name']} predicted")
    for ax, (key, label) in zip(axes, (("x", "north x [m]"), ("y", "east y [m]"), ("psi", "heading psi [deg]"))):
        ax.set_ylabel(label)
        ax.set_title(f"fit {fp[key]:.1f} %", fontsize=9, loc="right")
    axes[0].legend(loc="best", ncol=2)
    axes[-1].set_xlabel("time t [s]")
    fig.suptitle(f"prediction {validation['horizon_s']:g} s ahead of the data")
    return save(fig, path)


@styled
def plot_bench(result: Identification, path: str | Path) -> Path:
    """Towing-tank and thrust-stand forces, measured and fitted."""
    fig, axes = subplots(1, len(result.bench_fits), figsize=(6 * len(result.bench_fits), 4.5), squeeze=False)
    for ax, b in zip(axes[0], result.bench_fits):
        x = b["speed_m_s"] if b["kind"] == "tow" else np.arange(len(b["force_n"]))
        ax.plot(x, b["force_n"], "o", mfc="none", label="measured")
        ax.plot(x, b["model_n"], ".", color="tab:red", label="fitted model")
        ax.set_xlabel("speed [m/s]" if b["kind"] == "tow" else "row")
        ax.set_ylabel("drag [N]" if b["kind"] == "tow" else "net surge force [N]")
        ax.set_title(f"{b['kind']}: {b['name']}")
        ax.legend(loc="best")
    return save(fig, path)


def plot_identification(result: Identification, folder: str | Path, validation: dict | None = None) -> list[Path]:
    """Every figure of a fit into ``folder``: paths, headings, residuals, parameters (and validation, bench)."""
    folder = Path(folder)
    paths = [plot_parameters(result, folder / "parameters.png")]
    if result.predictions:
        paths += [plot_paths(result, folder / "paths.png"), plot_headings(result, folder / "headings.png"),
                  plot_residuals(result, folder / "residuals.png")]
    if validation is not None and validation.get("predictions"):
        paths.append(plot_validation(validation, folder / "validation.png"))
    if result.bench_fits:
        paths.append(plot_bench(result, folder / "bench.png"))
    return paths
