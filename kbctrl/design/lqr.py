"""LQR on surge speed and heading, with integral action on both, gain-scheduled over the cruise envelope.

Design (per trim, on the design model of :mod:`kbctrl.design.linearize`): the
state ``x = (u - u_ref, ssa(psi - psi_ref), r[, v], z_u, z_psi)`` with the
integrators ``z_u' = u - u_ref`` and ``z_psi' = ssa(psi - psi_ref)``, inputs
``(f - f0, alpha)``, and ``K`` from ``control.lqr`` with diagonal weights Q, R
(configs/lqr.yaml). Sway v is in the design state only when it feeds back on
(psi, u, r) (the coupled fidelity); in the paper fidelity at a straight trim it
does not, and a state with no weight and no influence would only make the
Riccati equation singular.

As a Simulator controller (:class:`LQRController`) it commands

    f = f_ff(u_ref) - K_f x,   x_br = x_br0,   alpha = -K_alpha x,

saturated to :class:`kbctrl.design.servo.InputLimits`. ``f_ff(u_ref)`` is the trim
frequency of the commanded speed (interpolated in the table of trims), a
feedforward that lets the integrator handle only the model error. With more
than one design, K is interpolated element-wise in the measured surge speed u
(clamped to the table's speeds); the trim speed u0 grows monotonically with f0,
so u indexes the envelope.

Anti-windup (switchable): clamping. An integrator does not integrate while
the input it drives most (z_u -> f, z_psi -> alpha, by the size of K) is
saturated and its error would push that input further into saturation.

Fidelity: a config holds the settings of the paper fidelity at its top level
and, in an optional ``coupled:`` block, the entries that differ on the coupled
fidelity (merged over the top level; :func:`fidelity_view`). The coupled
fidelity's straight trim is unstable (a sway-yaw pole at +0.131 1/s per Hz of
f0), so there v is a design state and the shipped config designs on the exact
Jacobian. A design held at one f0 is unstable at others (at 0.5 Hz when
designed at 2 Hz, both fidelities): the schedule is needed.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np

from kbctrl.design.linearize import CRUISE_F_HZ, DAMPING_METHODS, I_F, I_U, Linearization, linearize, trim_straight
from kbctrl.design.servo import PLANT_STATES, InputLimits, LinearLaw, Signal, plant, signal
from kbctrl.errors import ConfigError, UserError
from kbctrl.model.config import check_keys, number, number_list, read_yaml
from kbctrl.model.dynamics import FIDELITIES
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams
from kbctrl.resources import shipped

DEFAULT_LQR_CONFIG = shipped("lqr.yaml")
Q_NAMES = ("u", "psi", "r", "v", "z_u", "z_psi")
R_NAMES = ("f", "alpha")


@dataclass(frozen=True)
class LQRConfig:
    """Settings of configs/lqr.yaml (SI units; Q and R as diagonals by name)."""

    dt_s: float
    f_min_hz: float
    damping: str
    amplitude_frac: float
    q: dict
    r: dict
    schedule_f0_hz: tuple[float, ...]
    source: str = "<defaults>"
    fidelity: str = "paper"
    """The model fidelity these settings are for (the ``coupled:`` block merged in for "coupled")."""


def fidelity_view(data: dict, where: str, fidelity: str, allowed: tuple[str, ...]) -> dict:
    """The settings of a controller config for ``fidelity``: the top level, with its ``coupled:`` block
    merged over it for the coupled fidelity (mappings merged key by key, anything else replaced).

    ``allowed`` are the top-level keys the block may override; it is checked whatever the fidelity.
    """
    if fidelity not in FIDELITIES:
        raise UserError(f"unknown fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    block = data.get("coupled", {})
    if not isinstance(block, dict):
        raise ConfigError(f"{where}: coupled: expected a mapping of the entries that differ on the coupled "
                          f"fidelity, got {block!r}")
    check_keys(block, f"{where}: coupled", required=(), optional=allowed)
    base = {k: v for k, v in data.items() if k != "coupled"}
    if fidelity == "paper":
        return base
    return _merge(base, block)


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


_LQR_KEYS = ("dt_s", "f_min_hz", "damping", "weights", "schedule_f0_hz")


def load_lqr_config(path: str | Path = DEFAULT_LQR_CONFIG, fidelity: str = "paper") -> LQRConfig:
    """Read and check configs/lqr.yaml for ``fidelity``; raises ConfigError (a UserError) for any bad entry.

    Both fidelities' settings are checked, whichever is asked for.
    """
    where = str(path)
    raw = read_yaml(path)
    check_keys(raw, where, required=_LQR_KEYS, optional=("coupled",))
    views = {fid: fidelity_view(raw, where, fid, _LQR_KEYS) for fid in FIDELITIES}
    configs = {fid: _lqr_config(views[fid], where if fid == "paper" else f"{where} (coupled)", fid, str(path))
               for fid in FIDELITIES}
    if fidelity not in configs:
        raise UserError(f"unknown fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    return configs[fidelity]


def _lqr_config(data: dict, where: str, fidelity: str, source: str) -> LQRConfig:
    check_keys(data, where, required=_LQR_KEYS)
    dt = number(data["dt_s"], f"{where}: dt_s", positive=True)
    if abs(round(dt / 0.01) * 0.01 - dt) > 1e-9:
        raise ConfigError(f"{where}: dt_s: expected a multiple of the simulator's 0.01 s, got {dt!r}")
    f_min = number(data["f_min_hz"], f"{where}: f_min_hz", nonneg=True)
    method, frac = _damping(data["damping"], f"{where}: damping")
    w = data["weights"]
    if not isinstance(w, dict):
        raise ConfigError(f"{where}: weights: expected a mapping with Q and R, got {w!r}")
    check_keys(w, f"{where}: weights", required=("Q", "R"))
    q = _diag(w["Q"], f"{where}: weights: Q", required=("u", "psi", "r", "z_u", "z_psi"), optional=("v",))
    r = _diag(w["R"], f"{where}: weights: R", required=R_NAMES)
    grid = number_list(data["schedule_f0_hz"], f"{where}: schedule_f0_hz", lo=CRUISE_F_HZ[0], hi=CRUISE_F_HZ[1])
    if any(b <= a for a, b in zip(grid, grid[1:])):
        raise ConfigError(f"{where}: schedule_f0_hz: expected strictly increasing frequencies, got {grid}")
    return LQRConfig(dt, f_min, method, frac, q, r, tuple(grid), source, fidelity)


def _damping(entry, where: str) -> tuple[str, float]:
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a mapping with method and amplitude_frac, got {entry!r}")
    check_keys(entry, where, required=("method",), optional=("amplitude_frac",))
    if entry["method"] not in DAMPING_METHODS:
        raise ConfigError(f"{where}: method: expected one of {', '.join(DAMPING_METHODS)}, got {entry['method']!r}")
    frac = number(entry.get("amplitude_frac", 0.5), f"{where}: amplitude_frac", lo=0.0, hi=1.0)
    if frac == 0 and entry["method"] != "none":
        raise ConfigError(f"{where}: amplitude_frac: expected a value in (0, 1], got 0")
    return entry["method"], frac


def _diag(entry, where: str, required, optional=()) -> dict:
    """A diagonal weight by name; every entry must be > 0 (the weight positive definite)."""
    if not isinstance(entry, dict):
        raise ConfigError(f"{where}: expected a mapping of diagonal entries by name, got {entry!r}")
    check_keys(entry, where, required=required, optional=optional)
    out = {}
    for name, value in entry.items():
        x = number(value, f"{where}: {name}")
        if not x > 0:
            raise ConfigError(f"{where}: {name} = {value!r}: the weight must be positive definite "
                              "(every diagonal entry > 0)")
        out[name] = x
    return out


@dataclass(frozen=True)
class LQRDesign:
    """One LQR design at one trim: K (2, n) on ``states``, and what it was made from."""

    lin: Linearization
    states: tuple[str, ...]
    K: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    eig: np.ndarray
    """Closed-loop eigenvalues of the augmented design model (1/s)."""
    ff_hz_per_m_s: float
    """Feedforward slope df0/du0 of the trim (Hz per m/s)."""

    @property
    def f0_hz(self) -> float:
        return self.lin.trim.f0_hz

    @property
    def u0_m_s(self) -> float:
        return self.lin.trim.u0_m_s

    def law(self) -> LinearLaw:
        """The unsaturated controller in trim deviations (kbctrl.design.servo.LinearLaw), for analysis."""
        n_meas = len(PLANT_STATES)
        nx = len(self.states) - 2
        Sy = np.zeros((nx, n_meas))
        Sr = np.zeros((nx, 2))
        for k, name in enumerate(self.states[:nx]):
            Sy[k, PLANT_STATES.index(name)] = 1.0
            if name == "u":
                Sr[k, 0] = 1.0
            elif name == "psi":
                Sr[k, 1] = 1.0
        Ty = np.zeros((2, n_meas))
        Ty[0, PLANT_STATES.index("u")] = 1.0
        Ty[1, PLANT_STATES.index("psi")] = 1.0
        Kx, Kz = self.K[:, :nx], self.K[:, nx:]
        F = np.array([[self.ff_hz_per_m_s, 0.0], [0.0, 0.0]])
        return LinearLaw(Ac=np.zeros((2, 2)), Br=-np.eye(2), By=Ty, Cc=-Kz, Dr=Kx @ Sr + F, Dy=-Kx @ Sy,
                         states=("z_u", "z_psi"))


def design_lqr(lin: Linearization, q: dict, r: dict) -> LQRDesign:
    """LQR with integral action on u and psi at one linearisation (control.lqr).

    Parameters
    ----------
    lin : Linearization
        Its design model (exact A plus the equivalent damping) is used.
    q, r : dict
        Diagonal weights by name: Q on u [(m/s)^-2], psi [rad^-2], r [(rad/s)^-2],
        v [(m/s)^-2, only if v is a design state], z_u [(m)^-2], z_psi [(rad s)^-2];
        R on f [Hz^-2] and alpha [rad^-2].
    """
    P = plant(lin)
    A, B = P.A, P.B
    idx = {n: i for i, n in enumerate(PLANT_STATES)}
    core = ["u", "psi", "r"]
    couples = np.any(np.abs(A[[idx[n] for n in core], idx["v"]]) > 1e-12)
    phys = core + (["v"] if couples else [])
    if couples and "v" not in q:
        raise UserError("sway v feeds back on heading at this trim: the LQR weights need a Q entry for v")
    sel = [idx[n] for n in phys]
    n = len(phys)
    A_aug = np.zeros((n + 2, n + 2))
    A_aug[:n, :n] = A[np.ix_(sel, sel)]
    A_aug[n, phys.index("u")] = 1.0
    A_aug[n + 1, phys.index("psi")] = 1.0
    B_aug = np.vstack([B[sel], np.zeros((2, 2))])
    states = tuple(phys) + ("z_u", "z_psi")
    Q = np.diag([q[s] for s in states])
    R = np.diag([r[s] for s in R_NAMES])
    K, _, E = control.lqr(A_aug, B_aug, Q, R)
    ff = -lin.A_design[I_U, I_U] / lin.B[I_U, I_F]
    return LQRDesign(lin, states, np.asarray(K), Q, R, np.asarray(E), float(ff))


def resolve_fidelity(cfg, fidelity: str | None) -> str:
    """The fidelity to design on: the config's own unless one is named (then it must be the config's)."""
    if fidelity is None:
        return cfg.fidelity
    if fidelity != cfg.fidelity:
        raise ValueError(f"the config {cfg.source} was loaded for the {cfg.fidelity} fidelity, not {fidelity}: "
                         "load it with that fidelity")
    return fidelity


def schedule_lqr(params: VesselParams, cfg: LQRConfig, x_br0_m: float, f0_grid_hz: Sequence[float] | None = None,
                 fidelity: str | None = None) -> list[LQRDesign]:
    """Designs at each f0 of the schedule (configs/lqr.yaml) at x_br0 on the config's fidelity, by trim speed."""
    fidelity = resolve_fidelity(cfg, fidelity)
    grid = cfg.schedule_f0_hz if f0_grid_hz is None else tuple(f0_grid_hz)
    designs = []
    for f0 in grid:
        lin = linearize(params, trim_straight(params, f0, x_br0_m, fidelity), fidelity,
                        damping=cfg.damping, amplitude_frac=cfg.amplitude_frac)
        designs.append(design_lqr(lin, cfg.q, cfg.r))
    return sorted(designs, key=lambda d: d.u0_m_s)


def design_at(params: VesselParams, cfg: LQRConfig, f0_hz: float, x_br0_m: float,
              fidelity: str | None = None) -> LQRDesign:
    """The single design at (f0, x_br0)."""
    return schedule_lqr(params, cfg, x_br0_m, (f0_hz,), fidelity)[0]


@dataclass
class LQRController:
    """The LQR servo as a Simulator controller: ``controller(t, s) -> (f, x_br0, alpha)``.

    Parameters
    ----------
    designs : sequence of LQRDesign
        One design (fixed gains) or a schedule (gains interpolated in measured u).
    limits : InputLimits
    u_ref, psi_ref : float or callable t -> float
        Surge speed (m/s) and heading (rad) references.
    dt_s : float
        Sample time (s), a multiple of the simulator's step.
    anti_windup : bool
        Integrator clamping on (default) or off.
    """

    designs: Sequence[LQRDesign]
    limits: InputLimits
    u_ref: Signal
    psi_ref: Signal
    dt_s: float = 0.05
    anti_windup: bool = True
    z: np.ndarray = field(default_factory=lambda: np.zeros(2))

    def __post_init__(self):
        self.designs = sorted(self.designs, key=lambda d: d.u0_m_s)
        states = {d.states for d in self.designs}
        if len(states) != 1:
            raise ValueError("all scheduled designs must share one design state")
        self.states = self.designs[0].states
        self._u_table = np.array([d.u0_m_s for d in self.designs])
        self._f_table = np.array([d.f0_hz for d in self.designs])
        self._K_table = np.stack([d.K for d in self.designs])
        self._u_ref = signal(self.u_ref)
        self._psi_ref = signal(self.psi_ref)

    def reset(self) -> None:
        self.z = np.zeros(2)

    def gains(self, u_m_s: float) -> np.ndarray:
        """K (2, n) at the measured surge speed (clamped to the table's range)."""
        if len(self.designs) == 1:
            return self._K_table[0]
        K = np.empty_like(self._K_table[0])
        for i in np.ndindex(K.shape):
            K[i] = np.interp(u_m_s, self._u_table, self._K_table[(slice(None),) + i])
        return K

    def feedforward_hz(self, u_ref_m_s: float) -> float:
        """The trim frequency for the commanded speed (Hz)."""
        if len(self.designs) == 1:
            d = self.designs[0]
            return d.f0_hz + d.ff_hz_per_m_s * (u_ref_m_s - d.u0_m_s)
        return float(np.interp(u_ref_m_s, self._u_table, self._f_table))

    def __call__(self, t: float, s: np.ndarray) -> tuple[float, float, float]:
        u_ref, psi_ref = self._u_ref(t), self._psi_ref(t)
        e_u = s[I_U] - u_ref
        e_psi = ssa(s[2] - psi_ref)
        values = {"u": e_u, "psi": e_psi, "r": s[5], "v": s[4], "z_u": self.z[0], "z_psi": self.z[1]}
        x = np.array([values[n] for n in self.states])
        K = self.gains(s[I_U])
        da = -K @ x
        a_unsat = np.array([self.feedforward_hz(u_ref) + da[0], da[1]])
        a_sat = np.array(self.limits.saturate(*a_unsat))
        e = np.array([e_u, e_psi])
        if self.anti_windup:
            nz = len(self.states) - 2
            for j in range(2):
                i = int(np.argmax(np.abs(K[:, nz + j])))
                push = -K[i, nz + j] * e[j]       # how integrating e_j moves input i
                excess = a_unsat[i] - a_sat[i]
                if excess != 0 and push * excess > 0:
                    e[j] = 0.0
        self.z = self.z + self.dt_s * e
        return float(a_sat[0]), self.limits.x_br0_m, float(a_sat[1])


def controller_from_config(params: VesselParams, cfg: LQRConfig, f0_hz: float, x_br0_m: float,
                           u_ref: Signal | None = None, psi_ref: Signal = 0.0, scheduled: bool = False,
                           anti_windup: bool = True, fidelity: str | None = None) -> LQRController:
    """An LQR controller at (f0, x_br0) (or scheduled over the configured grid), on the config's fidelity."""
    fidelity = resolve_fidelity(cfg, fidelity)
    designs = schedule_lqr(params, cfg, x_br0_m, fidelity=fidelity) if scheduled else \
        [design_at(params, cfg, f0_hz, x_br0_m, fidelity)]
    if u_ref is None:
        u_ref = trim_straight(params, f0_hz, x_br0_m, fidelity).u0_m_s
    limits = InputLimits.at(params, x_br0_m, cfg.f_min_hz)
    return LQRController(designs, limits, u_ref, psi_ref, cfg.dt_s, anti_windup)
