"""Closed-loop analyses of the LQR and PID designs, and the ``python -m kbctrl.analysis`` CLI.

For either controller at a straight trim (f0, x_br0), on either fidelity (the
trim, the linearisation, the design and the nonlinear steps all on the one
chosen):

* the open-loop poles, the eigenvalues of the exact A at the trim (the coupled
  fidelity's straight cruise has an unstable sway-yaw pole);

* the loop transfer function broken at each actuator (``heading``: at alpha,
  ``surge``: at f; the other loop closed), its sensitivity S = 1 / (1 + L) and
  complementary sensitivity T = L / (1 + L);
* gain and phase margins and the gain-crossover frequency from
  ``control.stability_margins``. Phase crossings above the controller's
  Nyquist frequency pi / dt_s are ignored: the continuous loop means nothing
  there (a filtered PID on a double integrator approaches -180 deg only
  asymptotically, and the numerical crossing it produces at 1e7 rad/s is not a
  margin). A negative ``gm_db`` is a gain-reduction margin: heading is
  integrated twice (psi' = r and the integral action), so its loop is
  conditionally stable and the margin that counts is how far the gain may
  drop;
* steps of the linear closed loop (``control.step_response``,
  ``control.step_info``) and the same steps on the nonlinear vessel through
  :class:`kbctrl.sim.simulator.Simulator` (a 30 deg heading change and a 0.05 m/s
  surge change by default), from the trim, references stepped at t = 0;
* margins over the cruise envelope: at each f0 of the config's schedule the
  design retuned there (LQR and PID alike), and under ``held`` the design of
  the trim f0 held at the other f0 (what an unscheduled controller would meet).

The JSON keys (``fidelity``, ``trim``, ``A``, ``B``, ``damping``, ``loops``,
``step``, ``open_loop_poles``, ``closed_loop_poles`` and the keys inside them)
are a public interface. Poles are [re, im] pairs in 1/s; ``closed_loop_poles``
are the design model's, ``closed_loop_poles_exact`` those on the exact Jacobian
(without the paper fidelity's sway pole, which no controller moves: 0 there).
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import control
import numpy as np

from kbctrl.design import lqr as lqr_mod
from kbctrl.design import pid as pid_mod
from kbctrl.design.linearize import Linearization
from kbctrl.design.servo import (
    PLANT_INPUTS,
    PLANT_STATES,
    InputLimits,
    LinearLaw,
    Signal,
    closed_loop,
    feedback_poles,
    loop_at_input,
    plant,
    step_signal,
)
from kbctrl.model.params import VesselParams
from kbctrl.sim.simulator import Controller, SimResult, Simulator

CONTROLLERS = ("lqr", "pid")
DEFAULT_F0_HZ = 2.0
DEFAULT_XBR_FRAC = 0.133
"""x_br0 / L_fin by default: a ray position (2 of 15 gaps) near the yaw-authority optimum of the paper's Fig. 6."""
ENVELOPE_F0_HZ = (0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0)
LOOPS = {"heading": "alpha", "surge": "f"}
SETTLING_BAND = 0.02   # step_info's default: 2 % of the step


def margins(L: control.StateSpace, w_max_rad_s: float) -> dict:
    """Margins of the SISO loop ``L`` by control.stability_margins, phase crossings above w_max dropped.

    Returns gm_db (inf, null in JSON: no phase crossing below w_max), pm_deg, wc_rad_s
    (gain crossover), w180_rad_s (the phase crossover of gm), sm (the smallest |1 + L|
    for 1e-4 <= w <= w_max, the vector margin, 1 / max |S|).
    """
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        gm, pm, _, w180, wc, _ = control.stability_margins(L, returnall=True)
        gm, pm, w180, wc = (np.atleast_1d(x) for x in (gm, pm, w180, wc))
    keep = w180 <= w_max_rad_s
    gm, w180 = gm[keep], w180[keep]
    if gm.size and not np.all(np.isinf(gm)):
        i = int(np.argmin(np.abs(np.log(gm))))
        gm_db, w_g = 20 * math.log10(gm[i]), float(w180[i])
    else:
        gm_db, w_g = math.inf, math.nan
    if pm.size:
        j = int(np.argmin(np.abs(pm)))
        pm_deg, w_c = float(pm[j]), float(wc[j])
    else:
        pm_deg, w_c = math.inf, math.nan
    # The vector margin min |1 + L| (= 1 / peak |S|) on a dense grid up to w_max: stability_margins
    # only finds it at interior minima and reports inf for a monotone |1 + L|.
    w = np.logspace(-4, math.log10(w_max_rad_s), 2000)
    sm_grid = float(np.min(np.abs(1 + np.asarray(L(1j * w)).ravel())))
    return {"gm_db": gm_db, "pm_deg": pm_deg, "wc_rad_s": w_c, "w180_rad_s": w_g, "sm": sm_grid}


def step_metrics(t_s: np.ndarray, y: np.ndarray, step: float) -> dict:
    """Rise time (10-90 %), overshoot (% of the step) and 2 % settling time of y (deviation from its start).

    Uses control.step_info with the commanded step as the final value; a
    response that never reaches 90 % of the step has no rise time, and one
    outside the 2 % band at the end of the run has no settling time (None).
    """
    y = np.asarray(y, dtype=float)
    overshoot = max(0.0, float(np.max(y / step) - 1.0) * 100.0)
    out = {"rise_s": None, "overshoot_pct": overshoot, "settling_s": None}
    if abs(y[-1] - step) > SETTLING_BAND * abs(step) and np.max(y / step) < 0.9:
        return out
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            info = control.step_info(y, T=t_s, yfinal=step, SettlingTimeThreshold=SETTLING_BAND)
    except (IndexError, ValueError):
        return out
    out["rise_s"] = float(info["RiseTime"]) if np.isfinite(info["RiseTime"]) else None
    out["overshoot_pct"] = float(info["Overshoot"])
    settled = abs(y[-1] - step) <= SETTLING_BAND * abs(step)
    out["settling_s"] = float(info["SettlingTime"]) if settled and np.isfinite(info["SettlingTime"]) else None
    return out


@dataclass
class Setup:
    """A controller at one trim: its linear law for analysis and a factory for Simulator controllers."""

    kind: str
    lin: Linearization
    law: LinearLaw
    limits: InputLimits
    dt_s: float
    make: Callable[..., Controller]
    """make(u_ref, psi_ref, anti_windup=True) -> a Simulator controller."""
    design: dict = field(default_factory=dict)
    """What was designed: LQR K, Q, R and states, or the PID gains and spec."""

    @property
    def fidelity(self) -> str:
        return self.lin.fidelity


def setup_lqr(params: VesselParams, cfg: lqr_mod.LQRConfig, f0_hz: float, x_br0_m: float,
              scheduled: bool = False, fidelity: str | None = None) -> Setup:
    """The LQR at (f0, x_br0) on the config's fidelity; with ``scheduled`` the Simulator controller
    uses the whole gain schedule."""
    d = lqr_mod.design_at(params, cfg, f0_hz, x_br0_m, fidelity)
    designs = lqr_mod.schedule_lqr(params, cfg, x_br0_m, fidelity=fidelity) if scheduled else [d]
    limits = InputLimits.at(params, x_br0_m, cfg.f_min_hz)

    def make(u_ref, psi_ref, anti_windup=True):  # the one way to build the controller
        return lqr_mod.controller_from_config(params, cfg, f0_hz, x_br0_m, u_ref, psi_ref, scheduled, anti_windup,
                                              fidelity)

    design = {"states": list(d.states), "inputs": list(PLANT_INPUTS), "K": d.K,
              "Q": np.diag(d.Q), "R": np.diag(d.R), "design_eig": [[e.real, e.imag] for e in d.eig],
              "feedforward_hz_per_m_s": d.ff_hz_per_m_s, "scheduled": scheduled,
              "schedule_f0_hz": [x.f0_hz for x in designs]}
    return Setup("lqr", d.lin, d.law(), limits, cfg.dt_s, make, design)


def setup_pid(params: VesselParams, cfg: pid_mod.PIDConfig, f0_hz: float, x_br0_m: float,
              fidelity: str | None = None, scheduled: bool = False) -> Setup:
    """The PI/PID pair at (f0, x_br0) on the config's fidelity, tuned to the config's spec (or the config's
    fixed gains); with ``scheduled`` the Simulator controller retunes over the schedule and interpolates."""
    d = pid_mod.design_pid_at(params, cfg, f0_hz, x_br0_m, fidelity)
    schedule = pid_mod.schedule_pid(params, cfg, x_br0_m, fidelity=fidelity) if scheduled else ()
    gains = d.gains
    limits = InputLimits.at(params, x_br0_m, cfg.f_min_hz)

    def make(u_ref, psi_ref, anti_windup=True):  # the one way to build the controller
        return pid_mod.controller_from_config(d.lin, cfg, params, u_ref, psi_ref, anti_windup, scheduled)[0]

    surge, heading = cfg.specs_at(f0_hz)
    design = {"gains": gains.as_dict(), "tuned": cfg.gains is None,
              "spec": {"surge": vars(cfg.surge), "heading": vars(cfg.heading), "spec_f0_hz": cfg.spec_f0_hz,
                       "at_f0": {"surge": vars(surge), "heading": vars(heading)},
                       "ti_over_td": cfg.ti_over_td, "derivative": cfg.derivative, "derivative_n": cfg.derivative_n},
              "scheduled": scheduled, "schedule_f0_hz": [x.f0_hz for x in schedule] or [d.f0_hz],
              "feedforward_hz_per_m_s": d.ff_hz_per_m_s if scheduled else 0.0}
    return Setup("pid", d.lin, d.law(scheduled), limits, cfg.dt_s, make, design)


@dataclass
class LoopAnalysis:
    """One loop broken at its actuator: L, and its margins."""

    name: str
    channel: str
    L: control.StateSpace
    margins: dict

    @property
    def S(self) -> control.StateSpace:
        return control.feedback(control.ss([], [], [], [[1.0]]), self.L)

    @property
    def T(self) -> control.StateSpace:
        return control.feedback(self.L, control.ss([], [], [], [[1.0]]))


def analyse_loops(setup: Setup) -> dict[str, LoopAnalysis]:
    P = plant(setup.lin)
    w_max = math.pi / setup.dt_s
    out = {}
    for name, channel in LOOPS.items():
        L = loop_at_input(P, setup.law, channel)
        out[name] = LoopAnalysis(name, channel, L, margins(L, w_max))
    return out


@dataclass
class StepAnalysis:
    """A reference step on the linear closed loop and on the nonlinear vessel, on one time grid."""

    name: str
    amplitude: float
    """Step size: rad for heading, m/s for surge."""
    t_s: np.ndarray
    y_linear: np.ndarray
    y_nonlinear: np.ndarray
    input_linear: np.ndarray
    """The linear model's command (absolute f in Hz or alpha in rad), unsaturated."""
    sim: SimResult
    linear: dict
    nonlinear: dict
    limits: InputLimits

    @property
    def prediction_error(self) -> float:
        """max |y_nonlinear - y_linear| / |step|: how far the linear closed loop misses the vessel (-)."""
        return float(np.max(np.abs(self.y_nonlinear - self.y_linear)) / abs(self.amplitude))

    @property
    def saturated_fraction(self) -> float:
        """Fraction of the run with the loop's own input at a limit."""
        channel = LOOPS[self.name]
        u = self.sim.inputs[:, 0 if channel == "f" else 2]
        return float(np.mean(_at_limit(u, self.limits, PLANT_INPUTS.index(channel))))

    def as_dict(self) -> dict:
        channel = LOOPS[self.name]
        u_nl = self.sim.inputs[:, 0 if channel == "f" else 2]
        return {**self.nonlinear, "amplitude": self.amplitude, "unit": "rad" if self.name == "heading" else "m/s",
                "t_end_s": float(self.t_s[-1]), "final_error": float(self.y_nonlinear[-1] - self.amplitude),
                "linear": self.linear, "input": channel,
                "input_range_nonlinear": [float(u_nl.min()), float(u_nl.max())],
                "input_range_linear": [float(self.input_linear.min()), float(self.input_linear.max())],
                "saturated_fraction": self.saturated_fraction, "prediction_error": self.prediction_error}


def _at_limit(u: np.ndarray, limits: InputLimits, col: int) -> np.ndarray:
    if col == 0:
        return (u <= limits.f_min_hz + 1e-9) | (u >= limits.f_max_hz - 1e-9)
    return np.abs(u) >= limits.alpha_max_rad - 1e-9


def step_run(params: VesselParams, setup: Setup, name: str, amplitude: float, t_end_s: float,
             anti_windup: bool = True, fidelity: str | None = None) -> StepAnalysis:
    """The step ``name`` ("heading" or "surge") of size ``amplitude`` from the trim, linear and nonlinear.

    The nonlinear vessel is the setup's fidelity (``fidelity`` may name it, and must then agree).
    """
    fidelity = _same_fidelity(setup, fidelity)
    trim = setup.lin.trim
    u0, psi0 = trim.u0_m_s, float(trim.s[2])
    u_ref: Signal
    psi_ref: Signal
    if name == "heading":
        u_ref, psi_ref = u0, step_signal(psi0, psi0 + amplitude, 0.0)
        ref_in, out_state, idx_s = 1, "psi", 2
    elif name == "surge":
        u_ref, psi_ref = step_signal(u0, u0 + amplitude, 0.0), psi0
        ref_in, out_state, idx_s = 0, "u", 3
    else:
        raise ValueError(f"unknown step {name!r}")
    ctrl = setup.make(u_ref, psi_ref, anti_windup=anti_windup)
    sim = Simulator(params, fidelity=fidelity).run(trim.s, ctrl, t_end_s)
    t = sim.t_s
    y_nl = sim.states[:, idx_s] - trim.s[idx_s]
    cl = closed_loop(plant(setup.lin), setup.law)
    resp = control.step_response(cl, T=t, input=ref_in)
    y_all = np.asarray(resp.outputs).reshape(cl.noutputs, -1)
    outputs = list(PLANT_STATES) + list(PLANT_INPUTS)
    y_lin = amplitude * y_all[outputs.index(out_state)]
    channel = LOOPS[name]
    a0 = trim.a[0] if channel == "f" else trim.a[2]
    u_lin = a0 + amplitude * y_all[outputs.index(channel)]
    return StepAnalysis(name, amplitude, t, y_lin, y_nl, u_lin, sim, step_metrics(t, y_lin, amplitude),
                        step_metrics(t, y_nl, amplitude), setup.limits)


def _same_fidelity(setup: Setup, fidelity: str | None) -> str:
    if fidelity is not None and fidelity != setup.fidelity:
        raise ValueError(f"the {setup.kind} setup was designed on the {setup.fidelity} fidelity, not {fidelity}")
    return setup.fidelity


def step_sweep(params: VesselParams, setup: Setup, name: str, amplitudes, t_end_s: float,
               anti_windup: bool = True, fidelity: str | None = None) -> list[StepAnalysis]:
    """:func:`step_run` for each step size in ``amplitudes`` (rad or m/s)."""
    return [step_run(params, setup, name, float(a), t_end_s, anti_windup, fidelity) for a in amplitudes]


def envelope_margins(params: VesselParams, kind: str, cfg, x_br0_m: float, f0_hz: float,
                     fidelity: str | None = None) -> list[dict]:
    """Margins and the slowest closed-loop pole over the cruise envelope (the config's schedule_f0_hz).

    Each row is the design retuned at its own f0 (LQR: the gain schedule; PID: retuned to the
    spec at that f0, or the file's fixed gains, which cannot be retuned), and under ``held`` the
    design of ``f0_hz`` on the plant of that row's f0: the unscheduled controller.
    """
    lqr_mod.resolve_fidelity(cfg, fidelity)  # the config must be for the fidelity asked for
    if kind == "lqr":
        lqr_designs = lqr_mod.schedule_lqr(params, cfg, x_br0_m)
        base = lqr_mod.design_at(params, cfg, f0_hz, x_br0_m).law()
        designs = [(d.lin, d.law()) for d in lqr_designs]
    else:
        base = pid_mod.design_pid_at(params, cfg, f0_hz, x_br0_m).law()
        if cfg.gains is None:
            pid_designs = pid_mod.schedule_pid(params, cfg, x_br0_m)
        else:
            pid_designs = [pid_mod.design_pid_at(params, cfg, f, x_br0_m) for f in cfg.schedule_f0_hz]
        designs = [(d.lin, d.law(scheduled=cfg.gains is None)) for d in pid_designs]
    rows = []
    for lin, law in designs:
        row = _envelope_row(lin, law, cfg.dt_s)
        row["retuned"] = kind == "lqr" or cfg.gains is None
        held = _envelope_row(lin, base, cfg.dt_s)
        row["held"] = {k: held[k] for k in ("heading", "surge", "max_real_pole", "max_real_pole_exact")}
        rows.append(row)
    return rows


def _envelope_row(lin: Linearization, law: LinearLaw, dt_s: float) -> dict:
    P = plant(lin)
    row: dict[str, Any] = {"f0_hz": lin.trim.f0_hz, "u0_m_s": lin.trim.u0_m_s}
    for name, channel in LOOPS.items():
        m = margins(loop_at_input(P, law, channel), math.pi / dt_s)
        row[name] = {k: m[k] for k in ("gm_db", "pm_deg", "wc_rad_s")}
    eig = closed_loop_poles(lin, law)
    row["max_real_pole"] = float(np.max(eig.real))
    row["max_real_pole_exact"] = float(np.max(closed_loop_poles_exact(lin, law).real))
    return row


def closed_loop_poles(lin: Linearization, law: LinearLaw) -> np.ndarray:
    """Eigenvalues (1/s) of the linear closed loop: plant states (psi, u, v, r) and the controller's."""
    return np.linalg.eigvals(closed_loop(plant(lin), law).A)


def closed_loop_poles_exact(lin: Linearization, law: LinearLaw) -> np.ndarray:
    """The same loop closed on the exact Jacobian (no added damping), without an isolated sway pole
    (kbctrl.design.servo.feedback_poles): what the controller meets near the trim."""
    return feedback_poles(plant(lin, design=False), law)


@dataclass
class Analysis:
    """Everything ``python -m kbctrl.analysis`` reports, for one controller at one trim."""

    setup: Setup
    loops: dict[str, LoopAnalysis]
    steps: dict[str, StepAnalysis]
    poles: np.ndarray
    envelope: list[dict]
    meta: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        lin = self.setup.lin
        poles = sorted(self.poles, key=lambda z: (z.real, z.imag))
        exact = sorted(closed_loop_poles_exact(lin, self.setup.law), key=lambda z: (z.real, z.imag))
        return {
            **self.meta,
            "fidelity": lin.fidelity,
            "controller": self.setup.kind,
            "trim": lin.trim.as_dict(),
            "open_loop_poles": [[float(z.real), float(z.imag)] for z in lin.open_loop_poles],
            "A": lin.A,
            "B": lin.B,
            "A_design": lin.A_design,
            "discrete": {"dt_s": self.setup.dt_s, "method": "zoh", "A": (sd := lin.discrete(self.setup.dt_s)).A,
                         "B": sd.B, "of": "the design model A_design, B"},
            "damping": lin.damping.as_dict(),
            "limits": self.setup.limits.as_dict(),
            "dt_s": self.setup.dt_s,
            "design": self.setup.design,
            "loops": {name: loop.margins for name, loop in self.loops.items()},
            "step": {name: st.as_dict() for name, st in self.steps.items()},
            "closed_loop_poles": [[float(z.real), float(z.imag)] for z in poles],
            "closed_loop_poles_exact": [[float(z.real), float(z.imag)] for z in exact],
            "envelope": self.envelope,
        }


def analyse(params: VesselParams, setup: Setup, heading_step_rad: float = math.radians(30.0),
            surge_step_m_s: float = 0.05, t_heading_s: float = 100.0, t_surge_s: float = 30.0,
            anti_windup: bool = True, envelope_cfg=None, fidelity: str | None = None) -> Analysis:
    """Loops, margins, linear and nonlinear steps, poles (and the envelope table if ``envelope_cfg``),
    all on the setup's fidelity."""
    fidelity = _same_fidelity(setup, fidelity)
    loops = analyse_loops(setup)
    steps = {"heading": step_run(params, setup, "heading", heading_step_rad, t_heading_s, anti_windup, fidelity),
             "surge": step_run(params, setup, "surge", surge_step_m_s, t_surge_s, anti_windup, fidelity)}
    poles = closed_loop_poles(setup.lin, setup.law)
    env = [] if envelope_cfg is None else envelope_margins(params, setup.kind, envelope_cfg, setup.lin.trim.x_br0_m,
                                                           setup.lin.trim.f0_hz, fidelity)
    return Analysis(setup, loops, steps, poles, env)


def _flat_gains(g: dict) -> dict:
    return {"surge_kp": g["surge"]["kp_hz_per_m_s"], "surge_ti_s": g["surge"]["ti_s"],
            "heading_kp": g["heading"]["kp_rad_per_rad"], "heading_ti_s": g["heading"]["ti_s"],
            "heading_td_s": g["heading"]["td_s"], "heading_n": g["heading"]["n"]}
