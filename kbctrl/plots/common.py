"""Figures drawn from result objects. Compute modules never import this one."""
from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure

if TYPE_CHECKING:
    from matplotlib.typing import RcKeyType

    from kbctrl.sim.simulator import SimResult

# kbctrl's look, applied inside each plotting call (rc_context), never globally on import:
# importing kbctrl changes no matplotlib setting and picks no backend. Figures are
# matplotlib.figure.Figure objects saved directly, so no pyplot and no GUI are involved.
STYLE: dict[RcKeyType, Any] = {"figure.dpi": 110, "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 8}

F = TypeVar("F", bound=Callable[..., Any])


def styled(fn: F) -> F:
    """Run a plotting function inside kbctrl's style."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with mpl.rc_context(STYLE):
            return fn(*args, **kwargs)
    return wrapper  # type: ignore[return-value]


def subplots(nrows: int = 1, ncols: int = 1, figsize: tuple[float, float] = (8, 6), **kwargs) -> tuple[Figure, Any]:
    """A new Figure and its axes, as ``pyplot.subplots`` gives them, without pyplot."""
    with mpl.rc_context(STYLE):
        fig = Figure(figsize=figsize)
        axes = fig.subplots(nrows, ncols, **kwargs)
    return fig, axes


def save(fig: Figure, path: str | Path) -> Path:
    """Lay out and write a figure (PNG by the file's suffix); the folder is created."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with mpl.rc_context(STYLE):
        fig.tight_layout()
        fig.savefig(path)
    return path


@styled
def plot_timeseries(results: Sequence[SimResult], labels: Sequence[str], path: str | Path,
                    title: str = "", mark_t_s: float | None = None) -> Path:
    """The paper's Fig. 7 layout: u, v, r, psi on the left; the fin's F_surge, F_sway, M_yaw on the right."""
    fig, axes = subplots(4, 2, figsize=(11, 9), sharex=True)
    left = [(3, "surge u [m/s]", 1.0), (4, "sway v [m/s]", 1.0), (5, "yaw rate r [deg/s]", np.degrees(1)),
            (2, "heading psi [deg]", np.degrees(1))]
    right = [(0, "fin surge force F_surge [N]"), (1, "fin sway force F_sway [N]"), (2, "fin yaw moment M_yaw [N m]")]
    for res, label in zip(results, labels):
        for ax, (i, _, scale) in zip(axes[:, 0], left):
            ax.plot(res.t_s, res.states[:, i] * scale, label=label)
        for ax, (i, _) in zip(axes[:3, 1], right):
            ax.plot(res.t_s, res.tau[:, i], label=label)
        axes[3, 1].plot(res.t_s, res.energy_j, label=label)
    for ax, (_, ylabel, _) in zip(axes[:, 0], left):
        ax.set_ylabel(ylabel)
    for ax, (_, ylabel) in zip(axes[:3, 1], right):
        ax.set_ylabel(ylabel)
    axes[3, 1].set_ylabel("electrical energy [J]")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    for ax in axes.ravel():
        if mark_t_s is not None:
            ax.axvline(mark_t_s, color="0.5", ls=":", lw=1, label="deflection")
    axes[0, 0].legend(loc="best")
    axes[0, 1].legend(loc="best")
    if title:
        fig.suptitle(title)
    return save(fig, path)


@styled
def plot_paths(results: Sequence[SimResult], labels: Sequence[str], path: str | Path, title: str = "") -> Path:
    """Paths on NED axes: east horizontal, north vertical, equal scale; a dot marks the start."""
    fig, ax = subplots(figsize=(7, 6.5))
    for res, label in zip(results, labels):
        ax.plot(res.states[:, 1], res.states[:, 0], label=label)
    starts = np.unique(np.array([res.states[0, :2] for res in results]), axis=0)
    ax.plot(starts[:, 1], starts[:, 0], "ko", ms=4, label="start")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best")
    if title:
        ax.set_title(title)
    return save(fig, path)
