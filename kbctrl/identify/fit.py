"""Fitting the model's coefficients to logged runs and bench data, with their intervals.

The problem, top to bottom (notation of :mod:`kbctrl.identify.shooting`):

* **Variables:** the fitted config keys ``theta`` (scaled by their starting values) and
  the initial state ``s_j`` of every shooting interval of every log.
* **Residuals:** each logged sample's measured x, y, psi minus the model's prediction from
  its interval's initial state, divided by the channel's noise (psi wrapped); each
  towing-tank and thrust-stand force minus the model's, divided by that data set's noise.
* **Bounds:** from physical sense (:data:`FITTABLE`): coefficients positive and below 5,
  added masses in [0, 5], l_te where the config allows it (the fin on the hull, behind
  midship).
* **Solver:** Levenberg-Marquardt on the exact Jacobian (CasADi), the node states
  eliminated from each step by a Schur complement, so a step costs a few 6 x 6 solves
  per interval and one small solve for ``theta``. Directions that the data cannot see
  at all are left out of the step (:mod:`kbctrl.identify.identifiability`); the fit
  returns what can be fitted.
* **Noise:** each channel's standard deviation is given, or estimated from the residuals
  at the optimum (corrected for the degrees of freedom) and the fit repeated with it
  until it settles.
* **Intervals:** the covariance is the Gauss-Newton one, ``(J^T W J)^-1`` with the node
  states marginalised, times the residual variance at the optimum; 95 % intervals from
  Student's t.

Bench data are pure surge, with v = r = 0 and the fin straight (x_br = 0), taken from the
one model: the thrust stand measures the net surge force the vessel exerts when held at
``speed`` with the fin at (f, wavelength), ``(m + m_u) u'``; the tow measures the drag
``X_uu |u| u``, the fin's thrust minus that net force at f = 0 (the paper's Fig. 3 is the
hull's drag coefficient). Both are the same in either fidelity.
"""
from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import casadi as ca
import numpy as np
from scipy import stats

from kbctrl.errors import UserError
from kbctrl.identify.identifiability import Direction, describe
from kbctrl.identify.logs import BenchData, Log
from kbctrl.identify.shooting import H_MAX_S, Intervals, initial_states, make_intervals, predict, split_evenly
from kbctrl.io import write_json
from kbctrl.model.dynamics import NC, NP, NX, P_FIELDS, Model, model_for, param_vector
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams

# Config key -> (VesselParams field, bounds from physical sense as a function of the vessel).
FITTABLE: dict[str, tuple[str, Callable[[VesselParams], tuple[float, float]]]] = {
    "c_t": ("c_t", lambda p: (0.01, 5.0)),
    "c_d_surge": ("c_d_surge", lambda p: (0.01, 5.0)),
    "c_dc": ("c_dc", lambda p: (0.01, 5.0)),
    "c_d_fin": ("c_d_fin", lambda p: (0.01, 5.0)),
    "mass": ("m_kg", lambda p: (p.m_kg / 4, 4 * p.m_kg)),
    "i_z": ("i_z_kg_m2", lambda p: (p.i_z_kg_m2 / 4, 4 * p.i_z_kg_m2)),
    "a_surge": ("a_surge", lambda p: (0.0, 5.0)),
    "a_sway": ("a_sway", lambda p: (0.0, 5.0)),
    "a_yaw": ("a_yaw", lambda p: (0.0, 5.0)),
    "k_munk": ("k_munk", lambda p: (0.0, 1.5)),
    "k_lift": ("k_lift", lambda p: (0.0, 3.0)),
    "l_te": ("l_te_m", lambda p: (p.l_fin_m / 2, p.l_hull_m / 2)),
}
COUPLED_ONLY = ("k_munk", "k_lift")
CHANNELS = ("x", "y", "psi")
_LOG_FLOOR = 0.01
_MAX_STEP = 0.2  # log coordinates of a parameter near 0 (an added mass) are taken at this scale


def parse_fit_keys(text: str, fidelity: str = "paper") -> tuple[str, ...]:
    """``--fit c_t,c_d_surge``: the config keys to fit, checked; UserError for an unknown or repeated key."""
    keys = tuple(k.strip() for k in text.split(",") if k.strip())
    if not keys:
        raise UserError(f"--fit {text!r}: name at least one config key (fittable: {', '.join(FITTABLE)})")
    for k in keys:
        if k not in FITTABLE:
            raise UserError(f"--fit: '{k}' is not a fittable config key (fittable: {', '.join(FITTABLE)}; "
                            f"the geometry is measured, not fitted)")
        if fidelity == "paper" and k in COUPLED_ONLY:
            raise UserError(f"--fit: '{k}' acts in the coupled fidelity only; add --fidelity coupled")
    if len(set(keys)) != len(keys):
        raise UserError(f"--fit {text!r}: a key is named twice")
    return keys


@dataclass(frozen=True)
class FitSettings:
    """How the fit is set up."""

    interval_s: float = 6.0
    """Length of a shooting interval in s (each starts from its own estimated state)."""
    position_noise_m: float | None = None
    """Standard deviation of x and y; None: estimated from the residuals."""
    heading_noise_deg: float | None = None
    """Standard deviation of psi; None: estimated from the residuals."""
    max_iterations: int = 80
    structural_rtol: float = 1e-6
    """A singular value below this times the largest marks a combination the data cannot see."""
    weak_log_std: float = 0.5
    """A combination whose relative standard deviation exceeds this is reported as weakly identified."""
    h_max_s: float = H_MAX_S


@functools.cache
def bench_function(model: Model) -> ca.Function:
    """(speed, f, wavelength, p) -> net surge force on the held vessel, surge drag, and their d/dp."""
    u, f, lam = ca.SX.sym("u"), ca.SX.sym("f"), ca.SX.sym("lam")
    p = ca.SX.sym("p", NP)
    iw, im, ia = (P_FIELDS.index(k) for k in ("wavelength_m", "m_kg", "a_surge"))
    p_row = ca.vertcat(p[:iw], lam, p[iw + 1:])
    s = ca.vertcat(0, 0, 0, u, 0, 0)
    a = ca.vertcat(f, 0, 0)
    still = ca.DM.zeros(NC)
    net = p_row[im] * (1 + p_row[ia]) * model.dynamics(s, a, p_row, still)[3]
    drag = model.forces(s, a, p_row, still)[0][0] - net
    return ca.Function("kb_id_bench", [u, f, lam, p], [net, drag, ca.jacobian(net, p), ca.jacobian(drag, p)])


def bench_forces(model: Model, data: BenchData, p: np.ndarray, wavelength_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's force for each bench row, and its derivative with respect to p (n, NP)."""
    lam = np.where(np.isfinite(data.wavelength_m), data.wavelength_m, wavelength_m)
    fn = bench_function(model).map(data.n)
    net, drag, d_net, d_drag = fn(data.speed_m_s[None, :], data.f_hz[None, :], lam[None, :], p)
    if data.kind == "tow":
        return np.asarray(drag).ravel(), np.asarray(d_drag).T.reshape(data.n, NP)
    return np.asarray(net).ravel(), np.asarray(d_net).T.reshape(data.n, NP)


@dataclass
class _Evaluation:
    cost: float
    err: np.ndarray            # (n_obs, 3) prediction minus measurement (psi wrapped)
    r: np.ndarray              # weighted residuals of the logs (n_obs, 3)
    E: np.ndarray | None       # d r / d s_node (n_obs, 3, 6)
    F: np.ndarray | None       # d r / d theta (n_obs, 3, n_theta)
    bench_err: list[np.ndarray]
    rb: np.ndarray             # weighted bench residuals (n_b,)
    G: np.ndarray | None       # d rb / d theta (n_b, n_theta)
    y_hat: np.ndarray


class _Problem:
    """The least-squares problem: its variables, residuals and normal equations."""

    def __init__(self, model: Model, params: VesselParams, keys: Sequence[str], iv: Intervals,
                 bench: Sequence[BenchData], sigma: dict[str, float]):
        self.model, self.params, self.keys, self.iv, self.bench = model, params, tuple(keys), iv, tuple(bench)
        self.p0 = param_vector(params)
        self.idx = np.array([P_FIELDS.index(FITTABLE[k][0]) for k in keys], dtype=int)
        start = self.p0[self.idx]
        self.scale = np.where(np.abs(start) > 0, np.abs(start), 1.0)
        bounds = np.array([FITTABLE[k][1](params) for k in keys]).reshape(-1, 2)
        self.lo, self.hi = bounds[:, 0] / self.scale, bounds[:, 1] / self.scale
        self.sigma = dict(sigma)

    @property
    def n_theta(self) -> int:
        return len(self.idx)

    def p_of(self, theta: np.ndarray) -> np.ndarray:
        p = self.p0.copy()
        p[self.idx] = theta * self.scale
        return p

    def log_scale(self, theta: np.ndarray) -> np.ndarray:
        """The parameters' values (at least a floor), to turn d theta into d ln p."""
        return np.maximum(np.abs(theta * self.scale), _LOG_FLOOR)

    def evaluate(self, s0: np.ndarray, theta: np.ndarray, jacobian: bool) -> _Evaluation:
        p = self.p_of(theta)
        iv = self.iv
        w = 1.0 / np.array([self.sigma[c] for c in CHANNELS])
        if iv.n:
            pred = predict(self.model, iv, s0, p, jacobian)
            err = pred.y_hat - iv.y[iv.obs_sample]
            err[:, 2] = ssa(err[:, 2])
            y_hat = pred.y_hat
        else:
            pred, err, y_hat = None, np.zeros((0, 3)), np.zeros((0, 3))
        r = err * w
        E = F = G = None
        if jacobian:
            if pred is not None:
                assert pred.d_s is not None and pred.d_p is not None
                E = pred.d_s * w[None, :, None]
                F = pred.d_p[:, :, self.idx] * self.scale[None, None, :] * w[None, :, None]
            else:
                E, F = np.zeros((0, 3, NX)), np.zeros((0, 3, self.n_theta))
        bench_err, rb, gs = [], [], []
        for data in self.bench:
            force, d_force = bench_forces(self.model, data, p, self.params.wavelength_m)
            e = force - data.force_n
            bench_err.append(e)
            rb.append(e / self.sigma[data.kind])
            gs.append(d_force[:, self.idx] * self.scale[None, :] / self.sigma[data.kind])
        rb_all = np.concatenate(rb) if rb else np.zeros(0)
        if jacobian:
            G = np.vstack(gs) if gs else np.zeros((0, self.n_theta))
        cost = 0.5 * (float(np.sum(r ** 2)) + float(np.sum(rb_all ** 2)))
        return _Evaluation(cost, err, r, E, F, bench_err, rb_all, G, y_hat)

    def normal(self, ev: _Evaluation):
        """Per-interval blocks E^T E, E^T F, E^T r and the global F^T F, F^T r."""
        assert ev.E is not None and ev.F is not None and ev.G is not None
        n, j = self.iv.n, self.iv.obs_interval
        EtE = np.zeros((n, NX, NX))
        EtF = np.zeros((n, NX, self.n_theta))
        Etr = np.zeros((n, NX))
        np.add.at(EtE, j, np.einsum("kci,kcj->kij", ev.E, ev.E))
        np.add.at(EtF, j, np.einsum("kci,kcj->kij", ev.E, ev.F))
        np.add.at(Etr, j, np.einsum("kci,kc->ki", ev.E, ev.r))
        FtF = np.einsum("kci,kcj->ij", ev.F, ev.F) + ev.G.T @ ev.G
        Ftr = np.einsum("kci,kc->i", ev.F, ev.r) + ev.G.T @ ev.rb
        return EtE, EtF, Etr, FtF, Ftr

    def reduced_information(self, blocks) -> np.ndarray:
        """F^T F minus what the node states explain: the information about theta alone (Schur complement)."""
        EtE, EtF, _, FtF, _ = blocks
        if not len(EtE):
            return FtF
        reg = 1e-12 * np.trace(EtE, axis1=1, axis2=2)[:, None, None] * np.eye(NX)
        X = np.linalg.solve(EtE + reg, EtF)
        return FtF - np.einsum("nki,nkj->ij", EtF, X)


def _spectrum(info_theta: np.ndarray, problem: _Problem, theta: np.ndarray):
    """Eigen-decomposition of the information in log coordinates: singular values (descending) and vectors."""
    T = problem.log_scale(theta) / problem.scale      # d theta = T d ln p
    info_log = T[:, None] * info_theta * T[None, :]
    eig, vec = np.linalg.eigh(info_log)
    order = np.argsort(eig)[::-1]
    return np.sqrt(np.clip(eig[order], 0.0, None)), vec[:, order], T


def _seen_basis(problem: _Problem, info_theta: np.ndarray, theta: np.ndarray, rtol: float) -> np.ndarray:
    """A basis (in theta) of the directions the data see; the step is restricted to it."""
    if problem.n_theta == 0:
        return np.zeros((0, 0))
    sv, vec, T = _spectrum(info_theta, problem, theta)
    keep = sv > rtol * max(sv[0], 1e-300)
    return T[:, None] * vec[:, keep]


def _step(problem: _Problem, blocks, lam: float, basis: np.ndarray, theta: np.ndarray):
    """A Levenberg-Marquardt step, node states eliminated; theta projected onto its bounds."""
    EtE, EtF, Etr, FtF, Ftr = blocks
    n, nt = len(EtE), problem.n_theta
    damp = lam * np.diagonal(EtE, axis1=1, axis2=2) + 1e-12 * (1 + np.trace(EtE, axis1=1, axis2=2))[:, None]
    Ej = EtE + damp[:, :, None] * np.eye(NX)
    X = np.linalg.solve(Ej, np.concatenate([EtF, Etr[:, :, None]], axis=2)) if n else np.zeros((0, NX, nt + 1))
    XF, Xr = X[:, :, :nt], X[:, :, nt]
    d_theta = np.zeros(nt)
    if nt and basis.shape[1]:
        R = FtF + lam * np.diag(np.diag(FtF)) - np.einsum("nki,nkj->ij", EtF, XF)
        b = -Ftr + np.einsum("nki,nk->i", EtF, Xr)
        q = np.linalg.lstsq(basis.T @ R @ basis, basis.T @ b, rcond=None)[0]
        d_theta = basis @ q
        # A trust region on top of the damping: no coefficient moves by more than 20 % in a step,
        # so a weakly seen one cannot run to its bound while the others are still far off.
        limit = _MAX_STEP * np.maximum(np.abs(theta), 0.1)
        d_theta *= min(1.0, float(np.min(limit / np.maximum(np.abs(d_theta), 1e-300))))
        d_theta = np.clip(theta + d_theta, problem.lo, problem.hi) - theta
    d_s = -Xr - np.einsum("nkj,j->nk", XF, d_theta)
    return d_s, d_theta


def _levenberg_marquardt(problem: _Problem, s0: np.ndarray, theta: np.ndarray, fit_theta: bool,
                         settings: FitSettings, max_iterations: int):
    ev = problem.evaluate(s0, theta, jacobian=True)
    lam, it, converged = 1e-3, 0, False
    for it in range(1, max_iterations + 1):   # noqa: B007 (the count is returned)
        blocks = problem.normal(ev)
        basis = (_seen_basis(problem, problem.reduced_information(blocks), theta, settings.structural_rtol)
                 if fit_theta else np.zeros((problem.n_theta, 0)))
        while True:
            d_s, d_theta = _step(problem, blocks, lam, basis, theta)
            trial = problem.evaluate(s0 + d_s, theta + d_theta, jacobian=True)
            if np.isfinite(trial.cost) and trial.cost <= ev.cost:
                break
            lam *= 5.0
            if lam > 1e10:
                return s0, theta, ev, it, True    # no descent left: at the minimum to rounding
        gain = ev.cost - trial.cost
        s0, theta, ev = s0 + d_s, theta + d_theta, trial
        lam = max(lam / 3.0, 1e-9)
        if gain <= 1e-10 * max(ev.cost, 1e-300) and np.max(np.abs(d_theta), initial=0.0) < 1e-7:
            converged = True
            break
    return s0, theta, ev, it, converged


def estimate_states(model: Model, params: VesselParams, iv: Intervals, noise: dict[str, float],
                    iterations: int = 30) -> np.ndarray:
    """Each interval's initial state (N, 6) fitted to its observations, the parameters held."""
    problem = _Problem(model, params, (), iv, (), noise)
    s0, _, _, _, _ = _levenberg_marquardt(problem, initial_states(iv), np.zeros(0), False, FitSettings(), iterations)
    return s0


@dataclass
class Identification:
    """The fitted coefficients, their intervals, what the data can separate, and the fit's residuals.

    ``values``, ``std``, ``ci95`` and ``initial`` are by config key; ``std`` and ``ci95`` are
    None for a parameter in a combination the data cannot see. ``singular_values`` are those
    of the scaled (log-parameter) Jacobian with the node states marginalised.
    """

    keys: tuple[str, ...]
    fidelity: str
    values: dict[str, float]
    std: dict[str, float | None]
    ci95: dict[str, tuple[float, float] | None]
    initial: dict[str, float]
    identifiable: bool
    singular_values: np.ndarray
    unidentifiable: list[Direction]
    correlation: np.ndarray
    residual_rms: dict[str, float]
    noise: dict[str, float]
    noise_estimated: dict[str, bool]
    params: VesselParams
    logs: tuple[str, ...]
    bench: tuple[str, ...]
    iterations: int
    converged: bool
    wall_s: float
    validation: dict | None = None
    predictions: list[dict] = field(default_factory=list)
    """Per log: t_s, measured y, predicted y_hat (NaN where no interval predicts) and the interval starts."""
    bench_fits: list[dict] = field(default_factory=list)

    def report(self) -> dict:
        """The JSON report (see the README's Identification section)."""
        return {
            "fidelity": self.fidelity,
            "logs": list(self.logs), "bench": list(self.bench),
            "parameters": {k: {"value": self.values[k], "std": self.std[k],
                               "ci95": _listed(self.ci95[k]),
                               "initial": self.initial[k]} for k in self.keys},
            "identifiable": self.identifiable,
            "singular_values": self.singular_values.tolist(),
            "unidentifiable": [d.as_dict() for d in self.unidentifiable],
            "correlation": {"keys": list(self.keys), "matrix": self.correlation.tolist()},
            "residual_rms": self.residual_rms,
            "noise": {"sigma": self.noise, "estimated": self.noise_estimated},
            "validation": self.validation,
            "iterations": self.iterations, "converged": self.converged,
            "wall_s": self.wall_s,
        }

    def to_json(self, path: str | Path) -> Path:
        return write_json(path, self.report())


def _listed(ci: tuple[float, float] | None) -> list[float] | None:
    return None if ci is None else [ci[0], ci[1]]


def _noise_start(settings: FitSettings, bench: Sequence[BenchData]) -> tuple[dict[str, float], dict[str, bool]]:
    pos, head = settings.position_noise_m, settings.heading_noise_deg
    sigma = {"x": pos or 0.01, "y": pos or 0.01, "psi": math.radians(head) if head else math.radians(0.5)}
    estimated = {"x": pos is None, "y": pos is None, "psi": head is None}
    for data in bench:
        sigma[data.kind] = max(0.01 * float(np.sqrt(np.mean(data.force_n ** 2))), 1e-6)
        estimated[data.kind] = True
    return sigma, estimated


def _estimate_noise(problem: _Problem, ev: _Evaluation, n_free: int) -> dict[str, float]:
    """Each channel's standard deviation from its residuals, corrected for the parameters fitted."""
    m = ev.err.size + sum(e.size for e in ev.bench_err)
    factor = m / max(m - n_free, 1)
    out = {}
    if ev.err.size:
        for c, name in enumerate(CHANNELS):
            out[name] = float(np.sqrt(np.mean(ev.err[:, c] ** 2) * factor))
    for data, e in zip(problem.bench, ev.bench_err):
        out[data.kind] = float(np.sqrt(np.mean(e ** 2) * factor))
    return {k: max(v, 1e-9) for k, v in out.items()}


def _interval_stages(final_s: float, first_s: float = 2.0) -> list[float]:
    """Interval lengths from ``first_s``, doubling, to ``final_s``."""
    stages = []
    t = first_s
    while t < final_s * 0.75:
        stages.append(t)
        t *= 2
    return stages + [final_s]


def fit_logs(params: VesselParams, keys: Sequence[str], logs: Sequence[Log] = (), fidelity: str = "paper",
             tow: BenchData | None = None, thrust: BenchData | None = None,
             settings: FitSettings | None = None) -> Identification:
    """Fit config coefficients to logged runs and bench data.

    Parameters
    ----------
    params : VesselParams
        The starting vessel (its values of ``keys`` start the fit; the others are held).
    keys : sequence of str
        Config keys to fit (see :data:`FITTABLE`).
    logs : sequence of Log
        Logged runs (:func:`kbctrl.identify.logs.load_log`).
    fidelity : {"paper", "coupled"}
    tow, thrust : BenchData, optional
        Towing-tank and thrust-stand data (:func:`kbctrl.identify.logs.load_bench`).
    settings : FitSettings, optional

    Returns
    -------
    Identification
        Values, standard deviations, 95 % intervals, identifiability, residuals.

    Raises
    ------
    UserError
        With no data, or with keys that are not fittable.
    """
    t_start = time.perf_counter()
    settings = settings or FitSettings()
    keys = tuple(keys)
    for k in keys:
        if k not in FITTABLE:
            raise UserError(f"'{k}' is not a fittable config key (fittable: {', '.join(FITTABLE)})")
    bench = [d for d in (tow, thrust) if d is not None]
    if not logs and not bench:
        raise UserError("nothing to fit: give at least one log, towing-tank or thrust-stand data set")
    model = model_for(params, fidelity)
    sigma, estimated = _noise_start(settings, bench)
    theta: np.ndarray | None = None
    iterations, converged = 0, False
    previous: tuple[np.ndarray, np.ndarray] | None = None
    # Continuation in the interval length: a short interval's problem is nearly linear in the
    # coefficients, a long one's is sharper but has local minima far from the truth (more so on
    # the unstable coupled vessel); each stage starts from the last one's coefficients and noise.
    for interval_s in _interval_stages(settings.interval_s) if logs else [settings.interval_s]:
        spans = [split_evenly(lg, interval_s) for lg in logs]
        iv = make_intervals(list(logs), spans, settings.h_max_s)
        problem = _Problem(model, params, keys, iv, bench, sigma)
        if theta is None:
            theta = problem.p0[problem.idx] / problem.scale
        s0 = initial_states(iv) if iv.n else np.zeros((0, NX))
        if previous is not None:                  # nodes the last stage also had start where it ended
            same = np.isin(iv.node, previous[0])
            s0[same] = previous[1][np.searchsorted(previous[0], iv.node[same])]
        # The node states first, at the stage's starting coefficients; then everything together.
        s0, _, _, it, _ = _levenberg_marquardt(problem, s0, theta, False, settings, 20)
        iterations += it
        n_free = NX * iv.n + problem.n_theta
        for _round in range(6):
            s0, theta, ev, it, converged = _levenberg_marquardt(problem, s0, theta, True, settings,
                                                                settings.max_iterations)
            iterations += it
            new = _estimate_noise(problem, ev, n_free)
            change = max((abs(new[k] / problem.sigma[k] - 1) for k in new if estimated.get(k)), default=0.0)
            for k in new:
                if estimated.get(k):
                    problem.sigma[k] = new[k]
            if change < 0.05:
                break
        sigma = problem.sigma
        previous = (iv.node, s0)
    assert theta is not None
    ev = problem.evaluate(s0, theta, jacobian=True)
    return _summarise(problem, settings, s0, theta, ev, logs, estimated, iterations, converged,
                      time.perf_counter() - t_start)


def expected_precision(params: VesselParams, keys: Sequence[str], logs: Sequence[Log], fidelity: str = "paper",
                       settings: FitSettings | None = None) -> Identification:
    """The intervals a fit would give, from noise-free logs of the true vessel (``params``).

    The logs' states must be exact (logged u, v, r; see
    :func:`kbctrl.identify.excitation.simulate_log`), the noise is the settings' (default
    1 cm and 0.5 deg); the covariance is the Gauss-Newton one at the truth.
    """
    t_start = time.perf_counter()
    settings = settings or FitSettings(position_noise_m=0.01, heading_noise_deg=0.5)
    sigma, estimated = _noise_start(settings, ())
    model = model_for(params, fidelity)
    iv = make_intervals(list(logs), [split_evenly(lg, settings.interval_s) for lg in logs], settings.h_max_s)
    problem = _Problem(model, params, keys, iv, (), sigma)
    theta = problem.p0[problem.idx] / problem.scale
    s0 = initial_states(iv)
    ev = problem.evaluate(s0, theta, jacobian=True)
    return _summarise(problem, settings, s0, theta, ev, logs, {k: False for k in estimated}, 0, True,
                      time.perf_counter() - t_start, residual_variance=1.0)


def _summarise(problem: _Problem, settings: FitSettings, s0: np.ndarray, theta: np.ndarray, ev: _Evaluation,
               logs: Sequence[Log], estimated: dict[str, bool], iterations: int, converged: bool,
               wall_s: float, residual_variance: float | None = None) -> Identification:
    keys, nt = problem.keys, problem.n_theta
    blocks = problem.normal(ev)
    info = problem.reduced_information(blocks)
    m = ev.err.size + ev.rb.size
    dof = max(m - NX * problem.iv.n - nt, 1)
    # The residual variance at the optimum (1 when the noise is estimated from the residuals).
    s2 = 2 * ev.cost / dof if residual_variance is None else residual_variance
    sv, vec, T = _spectrum(info, problem, theta)
    structural = sv <= settings.structural_rtol * max(sv[0] if nt else 0.0, 1e-300)
    weak = ~structural & (math.sqrt(s2) / np.where(sv > 0, sv, 1e-300) > settings.weak_log_std)
    # Covariance within the directions the data see, in log coordinates, then in the parameters' units.
    keep = ~structural
    cov_log = (vec[:, keep] / sv[keep] ** 2) @ vec[:, keep].T * s2 if keep.any() else np.zeros((nt, nt))
    values_vec = theta * problem.scale
    log_scale = problem.log_scale(theta)
    cov = log_scale[:, None] * cov_log * log_scale[None, :]
    blind = np.zeros(nt, dtype=bool)
    if structural.any():
        null = vec[:, structural]
        blind = np.max(np.abs(null), axis=1) > 0.02
    t95 = float(stats.t.ppf(0.975, dof))
    values = {k: float(v) for k, v in zip(keys, values_vec)}
    std: dict[str, float | None] = {}
    ci: dict[str, tuple[float, float] | None] = {}
    for i, k in enumerate(keys):
        if blind[i]:
            std[k], ci[k] = None, None
        else:
            sd = float(math.sqrt(max(cov[i, i], 0.0)))
            std[k], ci[k] = sd, (values[k] - t95 * sd, values[k] + t95 * sd)
    d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
    corr = cov / d[:, None] / d[None, :]
    corr[blind, :] = np.nan
    corr[:, blind] = np.nan
    all_values = {k: float(getattr(problem.params, f)) for k, (f, _) in FITTABLE.items()}
    all_values.update(values)
    directions = describe(keys, all_values, log_scale.tolist(), vec, sv, structural, weak, math.sqrt(s2))
    fitted = problem.params.replace(**{FITTABLE[k][0]: values[k] for k in keys})
    rms: dict[str, float] = {}
    if ev.err.size:
        err_rms = np.sqrt(np.mean(ev.err ** 2, axis=0))
        rms.update({"x_m": float(err_rms[0]), "y_m": float(err_rms[1]), "psi_deg": float(np.degrees(err_rms[2]))})
    for data, e in zip(problem.bench, ev.bench_err):
        rms[f"{data.kind}_n"] = float(np.sqrt(np.mean(e ** 2)))
    noise = {("x_m" if k == "x" else "y_m" if k == "y" else "psi_deg" if k == "psi" else f"{k}_n"):
             (math.degrees(v) if k == "psi" else v) for k, v in problem.sigma.items()
             if k not in CHANNELS or problem.iv.n}
    noise_est = {("x_m" if k == "x" else "y_m" if k == "y" else "psi_deg" if k == "psi" else f"{k}_n"): v
                 for k, v in estimated.items() if k not in CHANNELS or problem.iv.n}
    return Identification(
        keys=keys, fidelity=problem.model.fidelity, values=values, std=std, ci95=ci,
        initial={k: float(problem.p0[i]) for k, i in zip(keys, problem.idx)},
        identifiable=not (structural.any() or weak.any()), singular_values=sv, unidentifiable=directions,
        correlation=corr, residual_rms=rms, noise=noise, noise_estimated=noise_est, params=fitted,
        logs=tuple(lg.name for lg in logs), bench=tuple(d.name for d in problem.bench), iterations=iterations,
        converged=converged, wall_s=wall_s, predictions=_predictions(problem, ev, logs),
        bench_fits=[{"kind": d.kind, "name": d.name, "speed_m_s": d.speed_m_s, "f_hz": d.f_hz,
                     "force_n": d.force_n, "model_n": d.force_n + e} for d, e in zip(problem.bench, ev.bench_err)])


def _predictions(problem: _Problem, ev: _Evaluation, logs: Sequence[Log]) -> list[dict]:
    iv = problem.iv
    out = []
    for i, lg in enumerate(logs):
        mask = iv.log_of[iv.obs_sample] == i
        y_hat = np.full((lg.n, 3), np.nan)
        local = iv.obs_sample[mask] - np.flatnonzero(iv.log_of == i)[0]
        y_hat[local] = ev.y_hat[mask]
        starts = iv.t_s[iv.node[iv.log_of[iv.node] == i]]
        out.append({"name": lg.name, "t_s": lg.t_s, "y": lg.y, "y_hat": y_hat, "interval_starts_s": starts})
    return out
