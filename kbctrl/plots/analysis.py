"""Figures of kbctrl.analysis results: Bode plots of L, S, T; linear against nonlinear steps; envelope margins.

Drawing only: the numbers come from :mod:`kbctrl.analysis`; frequency
responses are evaluated with ``control.frequency_response``.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import control
import numpy as np

from kbctrl.analysis.loops import LOOPS, Analysis, LoopAnalysis, StepAnalysis
from kbctrl.plots.common import save, styled, subplots

OMEGA = np.logspace(-3, 2, 600)  # rad/s


def _response(sys, omega=OMEGA):
    r = control.frequency_response(sys, omega)
    mag = np.asarray(r.magnitude).ravel()
    phase = np.degrees(np.unwrap(np.asarray(r.phase).ravel()))
    return mag, phase


@styled
def plot_bode(loops: Sequence[dict[str, LoopAnalysis]], labels: Sequence[str], path: str | Path,
              title: str = "") -> Path:
    """Per loop (columns): |L|, |S|, |T| in dB and the phase of L, for one or more designs."""
    fig, axes = subplots(2, 2, figsize=(12, 7.5), sharex=True)
    styles = ["-", "--", ":", "-."]
    for k, (design, label) in enumerate(zip(loops, labels)):
        ls = styles[k % len(styles)]
        for col, name in enumerate(LOOPS):
            loop = design[name]
            ax_m, ax_p = axes[0, col], axes[1, col]
            for sys, what, color in ((loop.L, "L", "C0"), (loop.S, "S", "C1"), (loop.T, "T", "C2")):
                mag, _ = _response(sys)
                ax_m.semilogx(OMEGA, 20 * np.log10(mag), ls, color=color, label=f"|{what}| {label}")
            _, phase = _response(loop.L)
            # Show the phase of L in (-360, 0], the window where its margins are read.
            phase = phase - 360 * np.ceil((phase[-1] - 0) / 360) if phase[-1] > 0 else phase
            ax_p.semilogx(OMEGA, phase, ls, color="C0", label=f"arg L {label}")
            m = loop.margins
            if math.isfinite(m["wc_rad_s"]):
                ax_m.axvline(m["wc_rad_s"], color="0.6", lw=0.8, ls=ls)
                ax_p.axvline(m["wc_rad_s"], color="0.6", lw=0.8, ls=ls)
                ax_p.annotate(f"PM {m['pm_deg']:.0f} deg", (m["wc_rad_s"], -180 + m["pm_deg"]),
                              textcoords="offset points", xytext=(5, 5 + 12 * k), fontsize=8)
    for col, (name, channel) in enumerate(LOOPS.items()):
        axes[0, col].set_title(f"{name} loop, broken at {channel}")
        axes[0, col].set_ylabel("magnitude [dB]")
        axes[0, col].set_ylim(-80, 80)
        axes[0, col].axhline(0, color="k", lw=0.6)
        axes[1, col].axhline(-180, color="k", lw=0.6)
        axes[1, col].set_ylabel("phase of L [deg]")
        axes[1, col].set_xlabel("frequency omega [rad/s]")
        axes[0, col].legend(loc="lower left", ncol=1)
        axes[1, col].legend(loc="lower left")
    if title:
        fig.suptitle(title)
    return save(fig, path)


@styled
def plot_steps(steps: Sequence[dict[str, StepAnalysis]], labels: Sequence[str], path: str | Path,
               title: str = "") -> Path:
    """Heading and surge steps: linear closed loop (dashed) and nonlinear vessel (solid), and the inputs."""
    fig, axes = subplots(2, 2, figsize=(12, 7.5), sharex="col")
    for k, (design, label) in enumerate(zip(steps, labels)):
        color = f"C{k}"
        for col, name in enumerate(LOOPS):
            st = design[name]
            scale = math.degrees(1) if name == "heading" else 1.0
            axes[0, col].plot(st.t_s, st.y_nonlinear * scale, "-", color=color, label=f"nonlinear {label}")
            axes[0, col].plot(st.t_s, st.y_linear * scale, "--", color=color, label=f"linear {label}")
            i_in = 2 if name == "heading" else 0
            in_scale = math.degrees(1) if name == "heading" else 1.0
            axes[1, col].plot(st.t_s, st.sim.inputs[:, i_in] * in_scale, "-", color=color, label=f"nonlinear {label}")
            axes[1, col].plot(st.t_s, st.input_linear * in_scale, "--", color=color, label=f"linear {label}")
    for col, name in enumerate(LOOPS):
        st = steps[0][name]
        scale = math.degrees(1) if name == "heading" else 1.0
        axes[0, col].axhline(st.amplitude * scale, color="k", lw=0.8, ls=":", label="reference")
        lim = st.limits
        if name == "heading":
            for sgn in (-1, 1):
                axes[1, col].axhline(sgn * math.degrees(lim.alpha_max_rad), color="r", lw=0.8, ls=":",
                                     label="alpha_max(x_br0)" if sgn > 0 else None)
            axes[0, col].set_ylabel("heading change psi - psi0 [deg]")
            axes[1, col].set_ylabel("trailing-segment angle alpha [deg]")
        else:
            for v, lab in ((lim.f_min_hz, "f limits"), (lim.f_max_hz, None)):
                axes[1, col].axhline(v, color="r", lw=0.8, ls=":", label=lab)
            axes[0, col].set_ylabel("surge-speed change u - u0 [m/s]")
            axes[1, col].set_ylabel("wave frequency f [Hz]")
        axes[0, col].set_title(f"{name} step")
        axes[1, col].set_xlabel("time t [s]")
        axes[0, col].legend(loc="best")
        axes[1, col].legend(loc="best")
    if title:
        fig.suptitle(title)
    return save(fig, path)


@styled
def plot_envelope(rows: Sequence[dict], path: str | Path, title: str = "", held_label: str | None = None) -> Path:
    """Phase margins, crossover frequencies and the slowest closed-loop pole over f0.

    Solid: the design at each f0 (retuned there); dashed, with ``held_label``: the rows' ``held`` entries,
    one design held over the envelope.
    """
    f0 = np.array([r["f0_hz"] for r in rows])
    fig, axes = subplots(1, 3, figsize=(13, 4))
    variants = [("", lambda r: r, "-")]
    if held_label is not None and all("held" in r for r in rows):
        variants.append((f", {held_label}", lambda r: r["held"], "--"))
    for suffix, pick, ls in variants:
        for k, (name, marker) in enumerate((("heading", "o"), ("surge", "s"))):
            color = f"C{k}"
            axes[0].plot(f0, [pick(r)[name]["pm_deg"] for r in rows], marker + ls, color=color,
                         label=f"{name} loop{suffix}")
            axes[1].semilogy(f0, [pick(r)[name]["wc_rad_s"] if pick(r)[name]["wc_rad_s"] is not None else np.nan
                                  for r in rows], marker + ls, color=color, label=f"{name} loop{suffix}")
        axes[2].plot(f0, [max(pick(r)["max_real_pole"], pick(r).get("max_real_pole_exact", -np.inf)) for r in rows],
                     "o" + ls, color="C3", label=f"slowest pole{suffix}")
    axes[0].axhline(0, color="r", lw=0.8, ls=":", label="unstable below")
    axes[0].set_ylabel("phase margin [deg]")
    axes[1].set_ylabel("gain crossover [rad/s]")
    axes[2].axhline(0, color="r", lw=0.8, ls=":", label="stability boundary")
    axes[2].set_ylabel("largest real part of closed-loop poles [1/s]")
    for ax in axes:
        ax.set_xlabel("trim wave frequency f0 [Hz]")
        ax.legend(loc="best", fontsize=8)
    if title:
        fig.suptitle(title)
    return save(fig, path)


@styled
def plot_analysis(res: Analysis, out_dir: str | Path) -> list[Path]:
    """bode.png, steps.png and (with an envelope) envelope.png for one analysis."""
    out_dir = Path(out_dir)
    kind = res.setup.kind.upper()
    trim = res.setup.lin.trim
    d = res.setup.lin.damping
    damping = "no added damping" if d.method == "none" else \
        f"design damping: describing function at {d.amplitude_frac:g} x full turn"
    tag = (f"{kind} at f0 = {trim.f0_hz:g} Hz, x_br0 = {trim.x_br0_m * 1000:.1f} mm, {res.setup.fidelity} fidelity "
           f"({damping})")
    paths = [plot_bode([res.loops], [kind], out_dir / "bode.png", title=f"Loops of the {tag}"),
             plot_steps([res.steps], [kind], out_dir / "steps.png", title=f"Steps of the {tag}")]
    if res.envelope:
        what = "retuned at each f0" if res.envelope[0].get("retuned", True) else "fixed gains"
        paths.append(plot_envelope(res.envelope, out_dir / "envelope.png", held_label=f"held at {trim.f0_hz:g} Hz",
                                   title=f"{kind} over the envelope, {res.setup.fidelity} fidelity ({what})"))
    return paths


@styled
def plot_sweep(sweeps: dict[str, Sequence[StepAnalysis]], path: str | Path, title: str = "") -> Path:
    """Linear against nonlinear over step size: prediction error, overshoot, settling time, saturation."""
    fig, axes = subplots(2, 2, figsize=(12, 7.5), sharex=True)
    for k, (label, steps) in enumerate(sweeps.items()):
        color = f"C{k}"
        heading = steps[0].name == "heading"
        x = np.array([abs(st.amplitude) for st in steps]) * (math.degrees(1) if heading else 1.0)
        axes[0, 0].plot(x, [100 * st.prediction_error for st in steps], "o-", color=color, label=label)
        axes[0, 1].plot(x, [st.nonlinear["overshoot_pct"] for st in steps], "o-", color=color,
                        label=f"nonlinear {label}")
        axes[0, 1].plot(x, [st.linear["overshoot_pct"] for st in steps], "x--", color=color, label=f"linear {label}")
        settle = lambda m: np.nan if m["settling_s"] is None else m["settling_s"]  # noqa: E731
        axes[1, 0].plot(x, [settle(st.nonlinear) for st in steps], "o-", color=color, label=f"nonlinear {label}")
        axes[1, 0].plot(x, [settle(st.linear) for st in steps], "x--", color=color, label=f"linear {label}")
        axes[1, 1].plot(x, [100 * st.saturated_fraction for st in steps], "o-", color=color, label=label)
    unit = "deg" if heading else "m/s"
    axes[0, 0].set_ylabel("max |nonlinear - linear| / step [%]")
    axes[0, 1].set_ylabel("overshoot [% of step]")
    axes[1, 0].set_ylabel("2 % settling time [s]")
    axes[1, 1].set_ylabel("time with the input at its limit [% of run]")
    for ax in axes[1]:
        ax.set_xlabel(f"{steps[0].name} step [{unit}]")
    for ax in axes.ravel():
        ax.legend(loc="best")
    if title:
        fig.suptitle(title)
    return save(fig, path)
