"""PI on surge speed (commanding f) and PID on heading (commanding alpha), tuned by loop shaping.

Specification (configs/pid.yaml): for each loop a gain-crossover frequency
``omega_c`` (rad/s) and a phase margin (deg) on the design model of
:mod:`kbctrl.linearize` (exact A plus the stated equivalent damping). Each loop
is tuned on its diagonal plant, G_u = u / f and G_psi = psi / alpha (the paper
fidelity decouples them at a straight trim; the analysis then reads the
margins with the other loop closed):

* PI, C(s) = Kp (1 + 1 / (Ti s)): its phase at omega_c,
  -atan(1 / (omega_c Ti)), must equal -180 deg + PM - arg G(j omega_c); this gives
  Ti, and |C G| = 1 at omega_c gives Kp.
* PID with a filtered derivative on the measurement,
  C(s) = Kp (1 + 1 / (Ti s) + Td s / (1 + Td s / N)), with the ratio Ti / Td and
  N fixed in the config: the phase condition is one equation in x = omega_c Td,
  solved on the rising branch of the PID's phase (the smallest Td that gives the
  lead, so the least noise gain), then Kp from |C G| = 1. An unreachable
  phase raises UserError.

As a Simulator controller (:class:`PIDController`), discretised at dt_s:
integrals by forward Euler, the derivative filter by backward Euler on the
wrapped heading increment; the derivative acts on the measured heading only,
so a reference step gives no derivative kick (it does not change the loop
transfer function). Commands f = f0 + PI, alpha = PID, x_br = x_br0, saturated
to :class:`kbctrl.servo.InputLimits`. Anti-windup (switchable): back-calculation,
each integral is driven by (a_saturated - a_unsaturated) / Tt with the tracking
time Tt = sqrt(Ti Td) for the PID and Ti / 2 for the PI (Astrom and Hagglund's
rules of thumb: between Td and Ti).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import brentq, minimize_scalar

from .config import check_keys, number, read_yaml
from .errors import ConfigError, UserError
from .io import atomic_write_text
from .geometry import ssa
from .linearize import Linearization
from .lqr import _damping
from .params import REPO_ROOT
from .servo import PLANT_STATES, InputLimits, LinearLaw, Signal, plant, signal

DEFAULT_PID_CONFIG = REPO_ROOT / "configs" / "pid.yaml"


@dataclass(frozen=True)
class LoopSpec:
    """A loop's specification: gain crossover (rad/s) and phase margin (deg)."""

    crossover_rad_s: float
    phase_margin_deg: float


@dataclass(frozen=True)
class PIDGains:
    """PI (surge) and PID (heading) gains.

    surge_kp in Hz per m/s, surge_ti_s in s; heading_kp in rad of alpha per rad
    of heading error, heading_ti_s, heading_td_s in s, heading_n (-) the
    derivative filter's bandwidth factor (filter time constant Td / N).
    """

    surge_kp: float
    surge_ti_s: float
    heading_kp: float
    heading_ti_s: float
    heading_td_s: float
    heading_n: float

    def as_dict(self) -> dict:
        return {"surge": {"kp_hz_per_m_s": self.surge_kp, "ti_s": self.surge_ti_s},
                "heading": {"kp_rad_per_rad": self.heading_kp, "ti_s": self.heading_ti_s,
                            "td_s": self.heading_td_s, "n": self.heading_n}}

    def law(self) -> LinearLaw:
        """The unsaturated controller in trim deviations (kbctrl.servo.LinearLaw).

        Controller states (I_u, I_psi, x_d): the two integrals and the derivative
        filter's state, with x_d' = -(N / Td) x_d + psi and
        D = -Kp N (psi - (N / Td) x_d) = -Kp Td s / (1 + Td s / N) psi.
        """
        kp_u, ki_u = self.surge_kp, self.surge_kp / self.surge_ti_s
        kp, ki, td, n = self.heading_kp, self.heading_kp / self.heading_ti_s, self.heading_td_s, self.heading_n
        iu, ipsi = PLANT_STATES.index("u"), PLANT_STATES.index("psi")
        Ac = np.diag([0.0, 0.0, -n / td])
        By = np.zeros((3, len(PLANT_STATES)))
        By[0, iu] = -ki_u
        By[1, ipsi] = -ki
        By[2, ipsi] = 1.0
        Br = np.array([[ki_u, 0.0], [0.0, ki], [0.0, 0.0]])
        Cc = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, kp * n * n / td]])
        Dy = np.zeros((2, len(PLANT_STATES)))
        Dy[0, iu] = -kp_u
        Dy[1, ipsi] = -kp * (1 + n)
        Dr = np.array([[kp_u, 0.0], [0.0, kp]])
        return LinearLaw(Ac, Br, By, Cc, Dr, Dy, ("I_u", "I_psi", "x_d"))


@dataclass(frozen=True)
class PIDConfig:
    """Settings of configs/pid.yaml."""

    dt_s: float
    f_min_hz: float
    damping: str
    amplitude_frac: float
    surge: LoopSpec
    heading: LoopSpec
    ti_over_td: float
    derivative_n: float
    gains: PIDGains | None
    """Fixed gains from the file (then no tuning), or None: tune from the spec."""
    source: str = "<defaults>"


def load_pid_config(path: str | Path = DEFAULT_PID_CONFIG) -> PIDConfig:
    """Read and check configs/pid.yaml (or a file written by :func:`write_gains_yaml`)."""
    where = str(path)
    data = read_yaml(path)
    check_keys(data, where, required=("dt_s", "f_min_hz", "damping", "surge", "heading"), optional=("gains",))
    dt = number(data["dt_s"], f"{where}: dt_s", positive=True)
    if abs(round(dt / 0.01) * 0.01 - dt) > 1e-9:
        raise ConfigError(f"{where}: dt_s: expected a multiple of the simulator's 0.01 s, got {dt!r}")
    f_min = number(data["f_min_hz"], f"{where}: f_min_hz", nonneg=True)
    method, frac = _damping(data["damping"], f"{where}: damping")
    surge = _spec(data["surge"], f"{where}: surge", ())
    heading = _spec(data["heading"], f"{where}: heading", ("ti_over_td", "derivative_n"))
    h = data["heading"]
    ratio = number(h["ti_over_td"], f"{where}: heading: ti_over_td", positive=True)
    n = number(h["derivative_n"], f"{where}: heading: derivative_n", positive=True)
    gains = _gains(data["gains"], f"{where}: gains") if "gains" in data else None
    return PIDConfig(dt, f_min, method, frac, surge, heading, ratio, n, gains, where)


def _spec(entry, where: str, extra) -> LoopSpec:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a mapping, got {entry!r}")
    check_keys(entry, where, required=("crossover_rad_s", "phase_margin_deg") + tuple(extra))
    wc = number(entry["crossover_rad_s"], f"{where}: crossover_rad_s", positive=True)
    pm = number(entry["phase_margin_deg"], f"{where}: phase_margin_deg", lo=0.0, hi=90.0, open_interval=True)
    return LoopSpec(wc, pm)


def _gains(entry, where: str) -> PIDGains:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a mapping with surge and heading, got {entry!r}")
    check_keys(entry, where, required=("surge", "heading"), optional=("tuned_at",))
    s, h = entry["surge"], entry["heading"]
    if not isinstance(s, dict) or not isinstance(h, dict):
        raise ConfigError(f"{where}: surge and heading must be mappings of gains")
    check_keys(s, f"{where}: surge", required=("kp_hz_per_m_s", "ti_s"))
    check_keys(h, f"{where}: heading", required=("kp_rad_per_rad", "ti_s", "td_s", "n"))
    g = [number(s["kp_hz_per_m_s"], f"{where}: surge: kp_hz_per_m_s", positive=True),
         number(s["ti_s"], f"{where}: surge: ti_s", positive=True),
         number(h["kp_rad_per_rad"], f"{where}: heading: kp_rad_per_rad", positive=True),
         number(h["ti_s"], f"{where}: heading: ti_s", positive=True),
         number(h["td_s"], f"{where}: heading: td_s", positive=True),
         number(h["n"], f"{where}: heading: n", positive=True)]
    return PIDGains(*g)


def write_gains_yaml(path: str | Path, cfg: PIDConfig, gains: PIDGains, tuned_at: dict) -> Path:
    """Write a PID config file holding ``gains`` (read back by :func:`load_pid_config`)."""
    data = {
        "dt_s": cfg.dt_s, "f_min_hz": cfg.f_min_hz,
        "damping": {"method": cfg.damping, "amplitude_frac": cfg.amplitude_frac},
        "surge": {"crossover_rad_s": cfg.surge.crossover_rad_s, "phase_margin_deg": cfg.surge.phase_margin_deg},
        "heading": {"crossover_rad_s": cfg.heading.crossover_rad_s,
                    "phase_margin_deg": cfg.heading.phase_margin_deg,
                    "ti_over_td": cfg.ti_over_td, "derivative_n": cfg.derivative_n},
        "gains": {**gains.as_dict(), "tuned_at": {k: float(v) for k, v in tuned_at.items()}},
    }
    text = ("# PID gains tuned by kbctrl.pid from the specification below (crossover, phase margin)\n"
            "# on the linear design model at tuned_at. Loaded as-is by kbctrl.pid.load_pid_config.\n")
    return atomic_write_text(path, text + yaml.safe_dump(data, sort_keys=False))


def _phase_deg(z: complex) -> float:
    return math.degrees(math.atan2(z.imag, z.real))


def tune_pi(G, spec: LoopSpec) -> tuple[float, float]:
    """(Kp, Ti) of a PI meeting ``spec`` on the SISO plant ``G`` (a python-control system)."""
    wc = spec.crossover_rad_s
    g = complex(G(1j * wc))
    phi_c = -180.0 + spec.phase_margin_deg - _phase_deg(g)
    phi_c = (phi_c + 180.0) % 360.0 - 180.0
    if not -90.0 < phi_c < 0.0:
        raise UserError(f"surge PI: a phase margin of {spec.phase_margin_deg:g} deg at {wc:g} rad/s needs "
                        f"{phi_c:.1f} deg from the PI, which gives between -90 and 0 deg")
    ti = 1.0 / (wc * math.tan(math.radians(-phi_c)))
    kp = 1.0 / abs(g * (1 + 1 / (1j * wc * ti)))
    return kp, ti


def _pid_shape(x: float, ratio: float, n: float) -> complex:
    """C(j wc) / Kp as a function of x = wc Td."""
    return 1 - 1j / (ratio * x) + 1j * x / (1 + 1j * x / n)


def tune_pid(G, spec: LoopSpec, ratio: float, n: float) -> tuple[float, float, float]:
    """(Kp, Ti, Td) of a filtered PID with Ti = ratio Td meeting ``spec`` on ``G``."""
    wc = spec.crossover_rad_s
    g = complex(G(1j * wc))
    phi_c = -180.0 + spec.phase_margin_deg - _phase_deg(g)
    phi_c = (phi_c + 180.0) % 360.0 - 180.0
    best = minimize_scalar(lambda lx: -_phase_deg(_pid_shape(math.exp(lx), ratio, n)),
                           bounds=(math.log(1e-3), math.log(1e3)), method="bounded")
    x_peak = math.exp(best.x)
    peak = _phase_deg(_pid_shape(x_peak, ratio, n))
    x_lo = 1e-4
    if not _phase_deg(_pid_shape(x_lo, ratio, n)) < phi_c < peak:
        raise UserError(f"heading PID: a phase margin of {spec.phase_margin_deg:g} deg at {wc:g} rad/s needs "
                        f"{phi_c:.1f} deg from the PID, beyond its {peak:.1f} deg at Ti/Td = {ratio:g}, N = {n:g}")
    x = brentq(lambda x: _phase_deg(_pid_shape(x, ratio, n)) - phi_c, x_lo, x_peak, xtol=1e-12)
    td = x / wc
    kp = 1.0 / abs(g * _pid_shape(x, ratio, n))
    return kp, ratio * td, td


def tune(lin: Linearization, cfg: PIDConfig) -> PIDGains:
    """Gains meeting the config's specification on the design model at ``lin`` (loop by loop)."""
    P = plant(lin)
    G_u = P[PLANT_STATES.index("u"), 0]
    G_psi = P[PLANT_STATES.index("psi"), 1]
    kp_u, ti_u = tune_pi(G_u, cfg.surge)
    kp, ti, td = tune_pid(G_psi, cfg.heading, cfg.ti_over_td, cfg.derivative_n)
    return PIDGains(kp_u, ti_u, kp, ti, td, cfg.derivative_n)


@dataclass
class PIDController:
    """The PI/PID pair as a Simulator controller: ``controller(t, s) -> (f, x_br0, alpha)``.

    Parameters
    ----------
    gains : PIDGains
    f0_hz : float
        Trim frequency the PI acts around (Hz).
    limits : InputLimits
    u_ref, psi_ref : float or callable t -> float
        References: surge speed (m/s) and heading (rad).
    dt_s : float
    anti_windup : bool
        Back-calculation on (default) or off.
    """

    gains: PIDGains
    f0_hz: float
    limits: InputLimits
    u_ref: Signal
    psi_ref: Signal
    dt_s: float = 0.05
    anti_windup: bool = True
    i_u: float = 0.0
    i_psi: float = 0.0
    d_psi: float = 0.0
    psi_prev: float | None = field(default=None, repr=False)

    def __post_init__(self):
        self._u_ref = signal(self.u_ref)
        self._psi_ref = signal(self.psi_ref)
        g = self.gains
        self.tt_u = g.surge_ti_s / 2
        self.tt_psi = math.sqrt(g.heading_ti_s * g.heading_td_s)

    def reset(self) -> None:
        self.i_u = self.i_psi = self.d_psi = 0.0
        self.psi_prev = None

    def __call__(self, t: float, s: np.ndarray) -> tuple[float, float, float]:
        g, dt = self.gains, self.dt_s
        e_u = self._u_ref(t) - s[3]
        e_psi = ssa(self._psi_ref(t) - s[2])
        if self.psi_prev is not None:
            tf = g.heading_td_s / g.heading_n
            self.d_psi = (tf * self.d_psi - g.heading_kp * g.heading_td_s * ssa(s[2] - self.psi_prev)) / (tf + dt)
        self.psi_prev = float(s[2])
        f_unsat = self.f0_hz + g.surge_kp * e_u + self.i_u
        alpha_unsat = g.heading_kp * e_psi + self.i_psi + self.d_psi
        f, alpha = self.limits.saturate(f_unsat, alpha_unsat)
        self.i_u += dt * g.surge_kp / g.surge_ti_s * e_u
        self.i_psi += dt * g.heading_kp / g.heading_ti_s * e_psi
        if self.anti_windup:
            self.i_u += dt * (f - f_unsat) / self.tt_u
            self.i_psi += dt * (alpha - alpha_unsat) / self.tt_psi
        return float(f), self.limits.x_br0_m, float(alpha)


def controller_from_config(lin: Linearization, cfg: PIDConfig, params, u_ref: Signal | None = None,
                           psi_ref: Signal = 0.0, anti_windup: bool = True) -> tuple[PIDController, PIDGains]:
    """The PID controller at the trim of ``lin``: the file's gains if it has them, else tuned to its spec."""
    gains = cfg.gains if cfg.gains is not None else tune(lin, cfg)
    limits = InputLimits.at(params, lin.trim.x_br0_m, cfg.f_min_hz)
    u_ref = lin.trim.u0_m_s if u_ref is None else u_ref
    return PIDController(gains, lin.trim.f0_hz, limits, u_ref, psi_ref, cfg.dt_s, anti_windup), gains
