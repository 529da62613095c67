"""PI on surge speed (commanding f) and PID on heading (commanding alpha), tuned by loop shaping, gain-scheduled.

Specification (configs/pid.yaml): for each loop a gain-crossover frequency
``omega_c`` (rad/s) and a phase margin (deg) on the design model of
:mod:`kbctrl.design.linearize` (exact A plus the stated equivalent damping). Each loop
is tuned on its diagonal plant, G_u = u / f and G_psi = psi / alpha (both
fidelities decouple them at a straight trim; the analysis then reads the
margins with the other loop closed):

* PI, C(s) = Kp (1 + 1 / (Ti s)): its phase at omega_c,
  -atan(1 / (omega_c Ti)), must equal -180 deg + PM - arg G(j omega_c); this gives
  Ti, and |C G| = 1 at omega_c gives Kp.
* PID on the measurement's derivative, C(s) = Kp (1 + 1 / (Ti s) + Td D(s)), with
  the ratio Ti / Td fixed in the config and D(s) either a filtered derivative
  s / (1 + Td s / N) of the heading (``derivative: filtered``, N in the config)
  or the measured yaw rate r (``derivative: yaw_rate``: D = s exactly, since
  psi' = r, so no filter lag and no N; then ``heading_n`` is inf). The phase
  condition is one equation in x = omega_c Td, solved on the rising branch of
  the PID's phase (the smallest Td that gives the lead, so the least noise
  gain), then Kp from |C G| = 1. An unreachable phase raises UserError, and so
  does a tuned loop that leaves a closed-loop pole in the right half-plane (the
  coupled fidelity's open loop is unstable, where a phase margin alone does not
  prove stability).

Crossovers scale with f0 (``spec_f0_hz``): every rate of the model scales with
the wave speed, so the plant at f0 is the plant at spec_f0 in a time scaled by
spec_f0 / f0 (G_f0(j w) = G_spec(j w spec_f0 / f0), tested). Tuned to
omega_c f0 / spec_f0 at every f0, the loop is the same in the vessel's own
time: Kp does not change and Ti, Td scale with 1 / f0. A PID tuned at cruise and
held at 0.5 Hz crosses over four times too fast in the slow vessel's time and is
unstable; :func:`schedule_pid` retunes it at each f0 of ``schedule_f0_hz``, and
:class:`PIDController` interpolates the gains (Kp, Ki = Kp / Ti, Kd = Kp Td) in
the measured surge speed, as the LQR does.

As a Simulator controller (:class:`PIDController`), discretised at dt_s:
integrals by forward Euler, the derivative filter by backward
Euler on the wrapped heading increment; the derivative acts on the measured
heading only, so a reference step gives no derivative kick (it does not change
the loop transfer function). Commands f = f_ff + PI, alpha = PID, x_br = x_br0,
saturated to :class:`kbctrl.design.servo.InputLimits`; f_ff is the trim f0 of a single
design or, scheduled, the trim frequency of the commanded speed (the LQR's
feedforward). Anti-windup (switchable): back-calculation, each integral is
driven by (a_saturated - a_unsaturated) / Tt with the tracking time
Tt = sqrt(Ti Td) for the PID and Ti / 2 for the PI (Astrom and Hagglund's rules
of thumb: between Td and Ti).

Fidelity: as in :mod:`kbctrl.design.lqr`, the top level of the config is the paper
fidelity's and an optional ``coupled:`` block holds what differs on the coupled
fidelity.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from scipy.optimize import brentq, minimize_scalar

from kbctrl.design.linearize import CRUISE_F_HZ, I_F, I_U, Linearization, linearize, trim_straight
from kbctrl.design.lqr import _damping, fidelity_view, resolve_fidelity
from kbctrl.design.servo import PLANT_STATES, InputLimits, LinearLaw, Signal, feedback_poles, plant, signal
from kbctrl.errors import ConfigError, UserError
from kbctrl.io import atomic_write_text
from kbctrl.model.config import check_keys, number, number_list, read_yaml
from kbctrl.model.dynamics import FIDELITIES
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams
from kbctrl.resources import shipped

DEFAULT_PID_CONFIG = shipped("pid.yaml")
DERIVATIVES = ("filtered", "yaw_rate")
DEFAULT_SCHEDULE_F0_HZ = (0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0)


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
    derivative filter's bandwidth factor (filter time constant Td / N; inf: the
    derivative is the measured yaw rate, unfiltered).
    """

    surge_kp: float
    surge_ti_s: float
    heading_kp: float
    heading_ti_s: float
    heading_td_s: float
    heading_n: float

    @property
    def derivative(self) -> str:
        return "yaw_rate" if math.isinf(self.heading_n) else "filtered"

    def as_dict(self) -> dict:
        return {"surge": {"kp_hz_per_m_s": self.surge_kp, "ti_s": self.surge_ti_s},
                "heading": {"kp_rad_per_rad": self.heading_kp, "ti_s": self.heading_ti_s,
                            "td_s": self.heading_td_s, "n": self.heading_n,
                            "derivative": self.derivative}}

    def law(self, ff_hz_per_m_s: float = 0.0) -> LinearLaw:
        """The unsaturated controller in trim deviations (kbctrl.design.servo.LinearLaw).

        Controller states (I_u, I_psi[, x_d]): the two integrals and, for the
        filtered derivative, its state x_d' = -(N / Td) x_d + psi with
        D = -Kp N (psi - (N / Td) x_d) = -Kp Td s / (1 + Td s / N) psi; with the
        yaw rate D = -Kp Td r. ``ff_hz_per_m_s``: the speed feedforward's slope
        (a scheduled controller's), added to the u_ref path.
        """
        kp_u, ki_u = self.surge_kp, self.surge_kp / self.surge_ti_s
        kp, td, n = self.heading_kp, self.heading_td_s, self.heading_n
        ki = kp / self.heading_ti_s
        iu, ipsi, ir = PLANT_STATES.index("u"), PLANT_STATES.index("psi"), PLANT_STATES.index("r")
        filtered = not math.isinf(n)
        nc = 3 if filtered else 2
        Ac = np.zeros((nc, nc))
        By = np.zeros((nc, len(PLANT_STATES)))
        By[0, iu] = -ki_u
        By[1, ipsi] = -ki
        Br = np.zeros((nc, 2))
        Br[0, 0] = ki_u
        Br[1, 1] = ki
        Cc = np.zeros((2, nc))
        Cc[0, 0] = 1.0
        Cc[1, 1] = 1.0
        Dy = np.zeros((2, len(PLANT_STATES)))
        Dy[0, iu] = -kp_u
        Dr = np.array([[kp_u + ff_hz_per_m_s, 0.0], [0.0, kp]])
        if filtered:
            Ac[2, 2] = -n / td
            By[2, ipsi] = 1.0
            Cc[1, 2] = kp * n * n / td
            Dy[1, ipsi] = -kp * (1 + n)
            states: tuple[str, ...] = ("I_u", "I_psi", "x_d")
        else:
            Dy[1, ipsi] = -kp
            Dy[1, ir] = -kp * td
            states = ("I_u", "I_psi")
        return LinearLaw(Ac, Br, By, Cc, Dr, Dy, states)


@dataclass(frozen=True)
class PIDConfig:
    """Settings of configs/pid.yaml for one fidelity."""

    dt_s: float
    f_min_hz: float
    damping: str
    amplitude_frac: float
    surge: LoopSpec
    heading: LoopSpec
    ti_over_td: float
    derivative_n: float
    """The derivative filter's N; inf for ``derivative: yaw_rate``."""
    gains: PIDGains | None
    """Fixed gains from the file (then no tuning), or None: tune from the spec."""
    source: str = "<defaults>"
    fidelity: str = "paper"
    spec_f0_hz: float | None = None
    """The f0 at which the crossovers hold (they scale with f0 / spec_f0_hz); None: fixed in rad/s."""
    schedule_f0_hz: tuple[float, ...] = DEFAULT_SCHEDULE_F0_HZ
    tuned_at: dict | None = None
    """Where fixed gains were tuned (f0_hz, x_br0_m, fidelity), as the gains file says."""

    @property
    def derivative(self) -> str:
        return "yaw_rate" if math.isinf(self.derivative_n) else "filtered"

    def specs_at(self, f0_hz: float) -> tuple[LoopSpec, LoopSpec]:
        """(surge, heading) specifications at trim frequency f0: crossovers scaled by f0 / spec_f0_hz."""
        k = 1.0 if self.spec_f0_hz is None else f0_hz / self.spec_f0_hz
        return (LoopSpec(self.surge.crossover_rad_s * k, self.surge.phase_margin_deg),
                LoopSpec(self.heading.crossover_rad_s * k, self.heading.phase_margin_deg))


_PID_KEYS = ("dt_s", "f_min_hz", "damping", "surge", "heading")
_PID_OPTIONAL = ("gains", "spec_f0_hz", "schedule_f0_hz")


def load_pid_config(path: str | Path = DEFAULT_PID_CONFIG, fidelity: str = "paper") -> PIDConfig:
    """Read and check configs/pid.yaml (or a file written by :func:`write_gains_yaml`) for ``fidelity``.

    Both fidelities' settings are checked, whichever is asked for.
    """
    where = str(path)
    raw = read_yaml(path)
    check_keys(raw, where, required=_PID_KEYS, optional=_PID_OPTIONAL + ("coupled",))
    configs = {}
    for fid in FIDELITIES:
        view = fidelity_view(raw, where, fid, _PID_KEYS + _PID_OPTIONAL)
        configs[fid] = _pid_config(view, where if fid == "paper" else f"{where} (coupled)", fid, where)
    if fidelity not in configs:
        raise UserError(f"unknown fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    return configs[fidelity]


def _pid_config(data: dict, where: str, fidelity: str, source: str) -> PIDConfig:
    check_keys(data, where, required=_PID_KEYS, optional=_PID_OPTIONAL)
    dt = number(data["dt_s"], f"{where}: dt_s", positive=True)
    if abs(round(dt / 0.01) * 0.01 - dt) > 1e-9:
        raise ConfigError(f"{where}: dt_s: expected a multiple of the simulator's 0.01 s, got {dt!r}")
    f_min = number(data["f_min_hz"], f"{where}: f_min_hz", nonneg=True)
    method, frac = _damping(data["damping"], f"{where}: damping")
    surge = _spec(data["surge"], f"{where}: surge", (), ())
    heading = _spec(data["heading"], f"{where}: heading", ("ti_over_td",),
                    ("derivative", "derivative_n"))
    h = data["heading"]
    ratio = number(h["ti_over_td"], f"{where}: heading: ti_over_td", positive=True)
    derivative = h.get("derivative", "filtered")
    if derivative not in DERIVATIVES:
        raise ConfigError(f"{where}: heading: derivative: expected one of {', '.join(DERIVATIVES)}, got {derivative!r}")
    if derivative == "filtered":
        if "derivative_n" not in h:
            raise ConfigError(f"{where}: heading: missing key 'derivative_n' (the filtered derivative's N)")
        n = number(h["derivative_n"], f"{where}: heading: derivative_n", positive=True)
    else:
        n = math.inf
    spec_f0 = None
    if "spec_f0_hz" in data:
        spec_f0 = number(data["spec_f0_hz"], f"{where}: spec_f0_hz", lo=CRUISE_F_HZ[0], hi=CRUISE_F_HZ[1])
    grid: tuple[float, ...] = DEFAULT_SCHEDULE_F0_HZ
    if "schedule_f0_hz" in data:
        grid = tuple(number_list(data["schedule_f0_hz"], f"{where}: schedule_f0_hz",
                                 lo=CRUISE_F_HZ[0], hi=CRUISE_F_HZ[1]))
        if any(q <= p for p, q in zip(grid, grid[1:])):
            raise ConfigError(f"{where}: schedule_f0_hz: expected strictly increasing frequencies, got {list(grid)}")
    gains = _gains(data["gains"], f"{where}: gains") if "gains" in data else None
    tuned_at = None
    if gains is not None and "tuned_at" in data["gains"]:
        tuned_at = data["gains"]["tuned_at"]
        if not isinstance(tuned_at, dict):
            raise ConfigError(f"{where}: gains: tuned_at: expected a mapping (f0_hz, x_br0_m, fidelity), "
                              f"got {tuned_at!r}")
        if tuned_at.get("fidelity", fidelity) not in FIDELITIES:
            raise ConfigError(f"{where}: gains: tuned_at: fidelity: expected one of {', '.join(FIDELITIES)}, "
                              f"got {tuned_at['fidelity']!r}")
    return PIDConfig(dt, f_min, method, frac, surge, heading, ratio, n, gains, source, fidelity, spec_f0, grid,
                     tuned_at)


def _spec(entry, where: str, extra, optional) -> LoopSpec:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a mapping, got {entry!r}")
    check_keys(entry, where, required=("crossover_rad_s", "phase_margin_deg") + tuple(extra), optional=optional)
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
    check_keys(h, f"{where}: heading", required=("kp_rad_per_rad", "ti_s", "td_s", "n"), optional=("derivative",))
    n = h["n"]
    if not (isinstance(n, float) and math.isinf(n) and n > 0):
        n = number(n, f"{where}: heading: n", positive=True)
    if "derivative" in h and h["derivative"] != ("yaw_rate" if math.isinf(n) else "filtered"):
        raise ConfigError(f"{where}: heading: derivative: {h['derivative']!r} does not match n = {n!r} "
                          "(n is .inf for the yaw rate, finite for the filtered derivative)")
    g = [number(s["kp_hz_per_m_s"], f"{where}: surge: kp_hz_per_m_s", positive=True),
         number(s["ti_s"], f"{where}: surge: ti_s", positive=True),
         number(h["kp_rad_per_rad"], f"{where}: heading: kp_rad_per_rad", positive=True),
         number(h["ti_s"], f"{where}: heading: ti_s", positive=True),
         number(h["td_s"], f"{where}: heading: td_s", positive=True),
         n]
    return PIDGains(*g)


def write_gains_yaml(path: str | Path, cfg: PIDConfig, gains: PIDGains, tuned_at: dict) -> Path:
    """Write a PID config file holding ``gains`` (read back by :func:`load_pid_config`).

    The file's top level is the settings of ``cfg``'s fidelity (no ``coupled:`` block).
    """
    heading = {"crossover_rad_s": cfg.heading.crossover_rad_s, "phase_margin_deg": cfg.heading.phase_margin_deg,
               "ti_over_td": cfg.ti_over_td, "derivative": cfg.derivative}
    if cfg.derivative == "filtered":
        heading["derivative_n"] = cfg.derivative_n
    data = {
        "dt_s": cfg.dt_s, "f_min_hz": cfg.f_min_hz,
        "damping": {"method": cfg.damping, "amplitude_frac": cfg.amplitude_frac},
        "surge": {"crossover_rad_s": cfg.surge.crossover_rad_s, "phase_margin_deg": cfg.surge.phase_margin_deg},
        "heading": heading,
        "schedule_f0_hz": list(cfg.schedule_f0_hz),
        "gains": {**gains.as_dict(), "tuned_at": {k: (v if isinstance(v, str) else float(v))
                                                   for k, v in tuned_at.items()}},
    }
    if cfg.spec_f0_hz is not None:
        data["spec_f0_hz"] = cfg.spec_f0_hz
    text = ("# PID gains tuned by kbctrl.design.pid from the specification below (crossover, phase margin)\n"
            "# on the linear design model at tuned_at. Loaded as-is by kbctrl.design.pid.load_pid_config.\n")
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
    """C(j wc) / Kp as a function of x = wc Td (n = inf: the unfiltered derivative)."""
    d = 1j * x if math.isinf(n) else 1j * x / (1 + 1j * x / n)
    return 1 - 1j / (ratio * x) + d


def tune_pid(G, spec: LoopSpec, ratio: float, n: float) -> tuple[float, float, float]:
    """(Kp, Ti, Td) of a PID with Ti = ratio Td (derivative filter N = n, inf: none) meeting ``spec`` on ``G``."""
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
        filt = "no filter" if math.isinf(n) else f"N = {n:g}"
        raise UserError(f"heading PID: a phase margin of {spec.phase_margin_deg:g} deg at {wc:g} rad/s needs "
                        f"{phi_c:.1f} deg from the PID, beyond its {peak:.1f} deg at Ti/Td = {ratio:g}, {filt}")
    x = brentq(lambda x: _phase_deg(_pid_shape(x, ratio, n)) - phi_c, x_lo, x_peak, xtol=1e-12)
    td = x / wc
    kp = 1.0 / abs(g * _pid_shape(x, ratio, n))
    return kp, ratio * td, td


def tune(lin: Linearization, cfg: PIDConfig) -> PIDGains:
    """Gains meeting the config's specification (crossovers at the trim's f0) on the design model at ``lin``.

    Raises UserError if a spec cannot be met or the tuned loops leave the design model unstable.
    """
    P = plant(lin)
    G_u = P[PLANT_STATES.index("u"), 0]
    G_psi = P[PLANT_STATES.index("psi"), 1]
    surge, heading = cfg.specs_at(lin.trim.f0_hz)
    kp_u, ti_u = tune_pi(G_u, surge)
    kp, ti, td = tune_pid(G_psi, heading, cfg.ti_over_td, cfg.derivative_n)
    gains = PIDGains(kp_u, ti_u, kp, ti, td, cfg.derivative_n)
    worst = float(np.max(feedback_poles(P, gains.law()).real))
    if not worst < 0:
        raise UserError(f"PID tuned at f0 = {lin.trim.f0_hz:g} Hz ({lin.fidelity} fidelity) leaves a closed-loop "
                        f"pole at {worst:+.4f} 1/s: raise the heading crossover or phase margin in {cfg.source}")
    return gains


@dataclass(frozen=True)
class PIDDesign:
    """The PID at one trim: the linearisation it was tuned on, its gains and the speed feedforward's slope."""

    lin: Linearization
    gains: PIDGains
    ff_hz_per_m_s: float
    """df0/du0 of the trim (Hz per m/s): the scheduled controller's feedforward slope."""

    @property
    def f0_hz(self) -> float:
        return self.lin.trim.f0_hz

    @property
    def u0_m_s(self) -> float:
        return self.lin.trim.u0_m_s

    def law(self, scheduled: bool = False) -> LinearLaw:
        """The linear law at the trim; ``scheduled`` adds the speed feedforward the scheduled controller has."""
        return self.gains.law(self.ff_hz_per_m_s if scheduled else 0.0)


def design_pid(lin: Linearization, cfg: PIDConfig) -> PIDDesign:
    """The PI (surge) and PID (heading) pair at ``lin``'s trim.

    Parameters
    ----------
    lin : Linearization
        The plant at the trim (:func:`kbctrl.design.linearize.linearize`).
    cfg : PIDConfig
        The config: fixed gains, or a crossover and phase-margin spec per loop.

    Returns
    -------
    PIDDesign
        The config's fixed gains if it has them, else gains tuned to its spec at this trim,
        and the surge feedforward in Hz per m/s.
    """
    gains = cfg.gains if cfg.gains is not None else tune(lin, cfg)
    return PIDDesign(lin, gains, float(-lin.A_design[I_U, I_U] / lin.B[I_U, I_F]))


def design_pid_at(params: VesselParams, cfg: PIDConfig, f0_hz: float, x_br0_m: float,
                  fidelity: str | None = None) -> PIDDesign:
    """The PID at (f0, x_br0) on the config's fidelity."""
    fidelity = resolve_fidelity(cfg, fidelity)
    lin = linearize(params, trim_straight(params, f0_hz, x_br0_m, fidelity), fidelity,
                    damping=cfg.damping, amplitude_frac=cfg.amplitude_frac)
    return design_pid(lin, cfg)


def schedule_pid(params: VesselParams, cfg: PIDConfig, x_br0_m: float, f0_grid_hz: Sequence[float] | None = None,
                 fidelity: str | None = None) -> list[PIDDesign]:
    """The PID retuned at each f0 of the schedule (configs/pid.yaml) at x_br0, ordered by trim speed."""
    if cfg.gains is not None:
        raise UserError(f"{cfg.source} holds fixed gains: a gain schedule needs the tuning specification alone")
    grid = cfg.schedule_f0_hz if f0_grid_hz is None else tuple(f0_grid_hz)
    designs = [design_pid_at(params, cfg, f0, x_br0_m, fidelity) for f0 in grid]
    return sorted(designs, key=lambda d: d.u0_m_s)


_SCHEDULED = ("kp_u", "ki_u", "kp", "ki", "kd", "tf")


def _coefficients(g: PIDGains) -> np.ndarray:
    """(Kp_u, Ki_u, Kp, Ki, Kd, filter time constant): the gains as the controller uses them."""
    tf = 0.0 if math.isinf(g.heading_n) else g.heading_td_s / g.heading_n
    return np.array([g.surge_kp, g.surge_kp / g.surge_ti_s, g.heading_kp, g.heading_kp / g.heading_ti_s,
                     g.heading_kp * g.heading_td_s, tf])


@dataclass
class PIDController:
    """The PI/PID pair as a Simulator controller: ``controller(t, s) -> (f, x_br0, alpha)``.

    Parameters
    ----------
    gains : PIDGains
        The gains of a single design (ignored when ``schedule`` is given).
    f0_hz : float
        Trim frequency the PI acts around (Hz), for a single design.
    limits : InputLimits
    u_ref, psi_ref : float or callable t -> float
        References: surge speed (m/s) and heading (rad).
    dt_s : float
    anti_windup : bool
        Back-calculation on (default) or off.
    schedule : sequence of PIDDesign
        Optional gain schedule: gains interpolated in the measured surge speed
        (clamped to the table's speeds) and the feedforward f_ff(u_ref) from the
        table of trims.
    """

    gains: PIDGains
    f0_hz: float
    limits: InputLimits
    u_ref: Signal
    psi_ref: Signal
    dt_s: float = 0.05
    anti_windup: bool = True
    schedule: Sequence[PIDDesign] = ()
    i_u: float = 0.0
    i_psi: float = 0.0
    d_psi: float = 0.0
    psi_prev: float | None = field(default=None, repr=False)

    def __post_init__(self):
        self._u_ref = signal(self.u_ref)
        self._psi_ref = signal(self.psi_ref)
        self.schedule = sorted(self.schedule, key=lambda d: d.u0_m_s)
        if self.schedule:
            if len({d.gains.derivative for d in self.schedule}) != 1:
                raise ValueError("all scheduled designs must use one kind of derivative")
            self.gains = self.schedule[0].gains
        self._u_table = np.array([d.u0_m_s for d in self.schedule])
        self._f_table = np.array([d.f0_hz for d in self.schedule])
        self._c_table = np.stack([_coefficients(d.gains) for d in self.schedule]) if self.schedule else None
        self._c_fixed = _coefficients(self.gains)
        self._yaw_rate = math.isinf(self.gains.heading_n)

    def reset(self) -> None:
        self.i_u = self.i_psi = self.d_psi = 0.0
        self.psi_prev = None

    def coefficients(self, u_m_s: float) -> dict:
        """The gains in use at measured surge speed u: Kp_u, Ki_u, Kp, Ki, Kd, tf (s)."""
        if self._c_table is None or len(self.schedule) == 1:
            c = self._c_fixed if self._c_table is None else self._c_table[0]
        else:
            c = np.array([np.interp(u_m_s, self._u_table, self._c_table[:, k]) for k in range(len(_SCHEDULED))])
        return dict(zip(_SCHEDULED, c))

    def feedforward_hz(self, u_ref_m_s: float) -> float:
        """f0 of a single design; scheduled, the trim frequency of the commanded speed (Hz)."""
        if not self.schedule:
            return self.f0_hz
        if len(self.schedule) == 1:
            d = self.schedule[0]
            return d.f0_hz + d.ff_hz_per_m_s * (u_ref_m_s - d.u0_m_s)
        return float(np.interp(u_ref_m_s, self._u_table, self._f_table))

    def __call__(self, t: float, s: np.ndarray) -> tuple[float, float, float]:
        dt = self.dt_s
        c = self.coefficients(s[3])
        ti_psi, td = c["kp"] / c["ki"], c["kd"] / c["kp"]
        u_ref, psi_ref = self._u_ref(t), self._psi_ref(t)
        e_u = u_ref - s[3]
        e_psi = ssa(psi_ref - s[2])
        if self._yaw_rate:
            self.d_psi = -c["kd"] * float(s[5])
        elif self.psi_prev is not None:
            self.d_psi = (c["tf"] * self.d_psi - c["kd"] * ssa(s[2] - self.psi_prev)) / (c["tf"] + dt)
        self.psi_prev = float(s[2])
        f_unsat = self.feedforward_hz(u_ref) + c["kp_u"] * e_u + self.i_u
        alpha_unsat = c["kp"] * e_psi + self.i_psi + self.d_psi
        f, alpha = self.limits.saturate(f_unsat, alpha_unsat)
        self.i_u += dt * c["ki_u"] * e_u
        self.i_psi += dt * c["ki"] * e_psi
        if self.anti_windup:
            self.i_u += dt * (f - f_unsat) / (c["kp_u"] / c["ki_u"] / 2)
            self.i_psi += dt * (alpha - alpha_unsat) / math.sqrt(ti_psi * td)
        return float(f), self.limits.x_br0_m, float(alpha)


def controller_from_config(lin: Linearization, cfg: PIDConfig, params, u_ref: Signal | None = None,
                           psi_ref: Signal = 0.0, anti_windup: bool = True,
                           scheduled: bool = False) -> tuple[PIDController, PIDGains]:
    """The PID controller at the trim of ``lin``: the file's gains if it has them, else tuned to its spec.

    ``scheduled``: retuned over the config's schedule_f0_hz (at lin's x_br0, on lin's fidelity) and interpolated.
    """
    design = design_pid(lin, cfg)
    limits = InputLimits.at(params, lin.trim.x_br0_m, cfg.f_min_hz)
    u_ref = lin.trim.u0_m_s if u_ref is None else u_ref
    schedule = schedule_pid(params, cfg, lin.trim.x_br0_m, fidelity=lin.fidelity) if scheduled else ()
    ctrl = PIDController(design.gains, lin.trim.f0_hz, limits, u_ref, psi_ref, cfg.dt_s, anti_windup, schedule)
    return ctrl, design.gains
