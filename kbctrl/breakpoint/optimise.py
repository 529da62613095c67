"""Where to divide the fin: the breaking point x_br that maximises yaw authority.

For a last-ray mean deflection theta_end,mean the trailing segment's angle follows
from the fin's geometry (docs/model.md), tan(alpha) = h_ref sin(theta_end) / x_br,
so one number, x_br in (0, L_fin], is the design choice.
:func:`optimise_breakpoint` finds the best one for an objective:

``"yaw-moment"``
    The fin thrust's yaw moment M_yaw (N m), the model's ``forces`` Function, at
    a given body velocity (u, v) and r = 0: ``flow="hover"`` (u = v = 0, the
    paper's Fig. 6), ``flow="cruise"`` (u = the steady straight-swimming surge
    speed at f) or ``flow=(u, v)`` in m/s. Maximised is sign(f) M_yaw, the
    moment in the direction the wave turns the vessel (a reversed wave, f < 0,
    mirrors the moment). The coupled fidelity's hydrodynamic moments (Munk,
    fin lift, cross-flow) do not depend on x_br and vanish at v = r = 0, so
    they are not part of it and cannot move its optimum.
``"turn-radius"``
    The steady turning radius sqrt(u^2 + v^2) / r (m) of a starboard turn (r > 0),
    minimised, with (u, v, r) the full steady balance ``velocity_residual(nu, a,
    p) = 0`` of the model.
``"yaw-rate"``
    The steady yaw rate r (rad/s) of the same balance, maximised.

Nothing here writes a force: every objective calls the model of the chosen
fidelity and :class:`~kbctrl.model.CoupledTerms`, so the lever arm is the
model's. In the paper fidelity the trailing segment's thrust acts at its
middle, lever ``l_te - x_br / 2``, which vanishes at x_br = 2 l_te (= L_fin
on the Knifebot); the coupled ``segment`` term puts it on the segment's own
line through the break point, lever ``l_te - x_br``, which vanishes at x_br =
l_te (half the fin) and reverses beyond, and so moves the static optimum to
a shorter segment.

How the optimum is made global (bracketing against a grid)
-----------------------------------------------------------
1. The objective is evaluated on a grid of ``n_per_ray`` points per ray gap over
   (0, L_fin] (default 8, i.e. every 2.5 mm; the ray positions k L_fin / 15 are
   grid points, so the best ray comes from the same evaluation). For the
   yaw moment this is one vectorised call (``Function.map``); for the turning
   objectives each grid point is a steady state, found by Newton continuation
   along the grid from a settled state at x_br = L_fin.
2. The best grid point brackets the optimum: the NLP (IPOPT on SX expressions of
   the model Functions, exact first and second derivatives) is solved with x_br
   bounded to the two grid cells around it and started from it. For the turning
   objectives the steady velocities (u, v, r) are decision variables too, tied
   to x_br by the three balance equations as equality constraints.
   Where the model has more than one steady turn for an input (the coupled
   fidelity with some terms off is bistable), the grid follows the turn the
   vessel reaches from rest at the anchor: the turn towards the deflection.
3. The answer is checked against the grid: it must be at least as good as the
   best grid point. The result is the global optimum unless another maximum,
   higher than the bracketed one, fits between two grid points (2.5 mm); the
   objectives here vary on the scale of centimetres.

x_br -> 0 sends alpha -> 90 deg while the trailing segment's force, proportional
to x_br, vanishes: M_yaw -> 0 and r -> 0 (an infinite radius). The grid starts
at one grid step and the NLP's lower bound is at least ``X_BR_MIN_FRAC`` L_fin, so
the endpoint is never evaluated where the turning objectives are undefined.

Solvers are built once per (params, fidelity, objective) and cached, so every
optimisation after the first reuses them.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from kbctrl.errors import UserError
from kbctrl.io import write_json
from kbctrl.model.dynamics import NP, CoupledTerms, model_for, param_vector
from kbctrl.model.fin import alpha_from_theta_end
from kbctrl.model.params import VesselParams
from kbctrl.sim.steady import SteadyStateError, steady_state, velocity_residual

OBJECTIVES = ("yaw-moment", "turn-radius", "yaw-rate")
UNITS = {"yaw-moment": "N m", "turn-radius": "m", "yaw-rate": "rad/s"}
X_BR_MIN_FRAC = 1e-4   # the NLP never goes below this fraction of L_fin
N_PER_RAY = 8          # grid points per ray gap (8: every 2.5 mm on the Knifebot)
_NEWTON_TOL = 1e-10    # |nu_dot| accepted for a steady state on the grid
_IPOPT_OPTS: dict[str, Any] = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False,
                               "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-9, "ipopt.max_iter": 100}


# --------------------------------------------------------------------------- input checks

def check_request(params: VesselParams, theta_end_rad: float, f_hz: float, objective: str,
                  flow: str | tuple[float, float] = "hover") -> None:
    """Raise :class:`UserError` (one line) for a request the optimiser cannot answer."""
    if objective not in OBJECTIVES:
        raise UserError(f"unknown objective {objective!r}: expected one of {', '.join(OBJECTIVES)}")
    theta = float(theta_end_rad)
    if not (math.isfinite(theta) and 0 < theta < math.pi / 2):
        raise UserError(f"theta_end must lie in (0, 90) deg, got {math.degrees(theta):g} deg")
    f = float(f_hz)
    if not math.isfinite(f):
        raise UserError(f"f must be a finite number, got {f_hz!r}")
    if abs(f) > params.f_max_hz:
        raise UserError(f"f = {f:g} Hz is beyond the configured limit f_max = {params.f_max_hz:g} Hz")
    if objective == "yaw-moment":
        if f == 0:
            raise UserError("f must be non-zero for the yaw-moment objective (no wave, no thrust to turn with)")
        if isinstance(flow, str):
            if flow not in ("hover", "cruise"):
                raise UserError(f"unknown flow state {flow!r}: expected 'hover', 'cruise' or a (u, v) pair in m/s")
        else:
            u, v = (float(x) for x in flow)
            if not (math.isfinite(u) and math.isfinite(v)):
                raise UserError(f"the surge and sway speeds must be finite numbers, got u = {u!r}, v = {v!r} m/s")
    else:
        if not f > 0:
            raise UserError(f"f must be positive for the {objective} objective (a steady turn needs "
                            f"forward thrust), got {f:g} Hz")
        if flow != "hover":
            raise UserError(f"the flow state (surge speed / cruise) applies to the yaw-moment objective only; "
                            f"{objective} uses the steady (u, v, r) balance")


def cruise_speed(params: VesselParams, f_hz: float, fidelity: str = "paper",
                 terms: CoupledTerms | None = None) -> float:
    """Steady straight-swimming surge speed u (m/s) at wave frequency f (alpha = 0; any x_br)."""
    return steady_state(params, (f_hz, params.l_fin_m, 0.0), fidelity, terms).u


# --------------------------------------------------------------------------- yaw moment

@functools.cache
def yaw_moment_function(params: VesselParams, fidelity: str = "paper",
                        terms: CoupledTerms | None = None) -> ca.Function:
    """(x_br, q = (theta_end, f, u, v), p) -> (M_yaw, dM_yaw/dx_br) from the model's ``forces``.

    The fin's yaw moment in N m at body velocity (u, v) m/s, r = 0, in still water, for
    the trailing-segment angle alpha = alpha_from_theta_end(theta_end, x_br); the
    derivative is CasADi's exact one (in N m per m).
    """
    model = model_for(params, fidelity, terms)
    x_br = ca.SX.sym("x_br")
    q = ca.SX.sym("q", 4)
    p = ca.SX.sym("p", NP)
    m_yaw = _yaw_moment_expr(model, params, x_br, q, p)
    return ca.Function("kb_bp_yaw_moment", [x_br, q, p], [m_yaw, ca.jacobian(m_yaw, x_br)],
                       ["x_br", "q", "p"], ["m_yaw", "dm_dxbr"])


def _yaw_moment_expr(model, params, x_br, q, p):
    theta_end, f, u, v = q[0], q[1], q[2], q[3]
    alpha = alpha_from_theta_end(theta_end, x_br, params)
    s = ca.vertcat(0, 0, 0, u, v, 0)
    tau = model.forces(s, ca.vertcat(f, x_br, alpha), p, ca.DM.zeros(2))[0]
    return tau[2]


@functools.cache
def _yaw_moment_map(params: VesselParams, fidelity: str, terms, n: int) -> ca.Function:
    """(x_br[1, n], theta_end[1, n], (f, u, v), p) -> M_yaw[1, n]: Function.map over the scalar moment.

    The flow state and p enter once and are repeated inside, so a call passes
    only the two rows that vary.
    """
    model = model_for(params, fidelity, terms)
    x_br = ca.SX.sym("x_br")
    q = ca.SX.sym("q", 4)
    p = ca.SX.sym("p", NP)
    m_yaw = ca.Function("kb_bp_m_yaw", [x_br, q, p], [_yaw_moment_expr(model, params, x_br, q, p)])
    xs = ca.MX.sym("x_br", 1, n)
    th = ca.MX.sym("theta_end", 1, n)
    fuv = ca.MX.sym("fuv", 3)
    pm = ca.MX.sym("p", NP)
    out = m_yaw.map(n)(xs, ca.vertcat(th, ca.repmat(fuv, 1, n)), ca.repmat(pm, 1, n))
    return ca.Function(f"kb_bp_m_yaw_map{n}", [xs, th, fuv, pm], [out])


@functools.cache
def _yaw_moment_solver(params: VesselParams, fidelity: str, terms) -> ca.Function:
    model = model_for(params, fidelity, terms)
    x_br = ca.SX.sym("x_br")
    q = ca.SX.sym("q", 4)
    p = ca.SX.sym("p", NP)
    scale = ca.SX.sym("scale")  # 1 / |best grid value|: an O(1) objective for the solver's tolerances
    m_yaw = _yaw_moment_expr(model, params, x_br, q, p)
    nlp = {"x": x_br, "p": ca.vertcat(q, p, scale), "f": -ca.sign(q[1]) * m_yaw * scale}
    return ca.nlpsol("kb_bp_yaw_moment_nlp", "ipopt", nlp, _IPOPT_OPTS)


def yaw_moment(params: VesselParams, x_br_m, theta_end_rad, f_hz: float, u_m_s: float = 0.0,
               v_m_s: float = 0.0, fidelity: str = "paper", terms: CoupledTerms | None = None) -> np.ndarray:
    """M_yaw (N m) at every pair of broadcast ``x_br_m`` (m) and ``theta_end_rad`` (rad), one mapped call.

    The result has the broadcast shape of the two arrays.
    """
    x, th = np.broadcast_arrays(np.asarray(x_br_m, dtype=float), np.asarray(theta_end_rad, dtype=float))
    n = x.size
    fn = _yaw_moment_map(params, fidelity, terms, n)
    m = fn(x.reshape(1, n), th.reshape(1, n), np.array([f_hz, u_m_s, v_m_s], dtype=float), param_vector(params))
    return np.asarray(m).reshape(x.shape)


@dataclass(frozen=True)
class YawMomentMap:
    """M_yaw over a grid of x_br and theta_end,mean at one flow state (the paper's Fig. 6)."""

    x_br_m: np.ndarray          # (n_x,)
    theta_end_rad: np.ndarray   # (n_theta,)
    m_yaw_nm: np.ndarray        # (n_theta, n_x)
    f_hz: float
    u_m_s: float
    v_m_s: float
    l_fin_m: float

    @property
    def x_br_frac(self) -> np.ndarray:
        return self.x_br_m / self.l_fin_m

    def ridge(self) -> np.ndarray:
        """The grid's best x_br (m) for each theta_end: argmax of sign(f) M_yaw along each row."""
        return self.x_br_m[np.argmax(np.sign(self.f_hz) * self.m_yaw_nm, axis=1)]


def yaw_moment_map(params: VesselParams, x_br_m: np.ndarray, theta_end_rad: np.ndarray, f_hz: float = 2.0,
                   u_m_s: float = 0.0, v_m_s: float = 0.0, fidelity: str = "paper",
                   terms: CoupledTerms | None = None) -> YawMomentMap:
    """M_yaw on the grid ``theta_end_rad x x_br_m`` as one vectorised CasADi call (Function.map)."""
    x = np.asarray(x_br_m, dtype=float).ravel()
    th = np.asarray(theta_end_rad, dtype=float).ravel()
    X, TH = np.meshgrid(x, th)
    m = yaw_moment(params, X, TH, f_hz, u_m_s, v_m_s, fidelity, terms)
    return YawMomentMap(x, th, m, float(f_hz), float(u_m_s), float(v_m_s), params.l_fin_m)


# --------------------------------------------------------------------------- steady turns

@functools.cache
def _turn_functions(params: VesselParams, fidelity: str, terms):
    """Newton for the steady (u, v, r) at (x_br, theta_end, f), and the two turning NLPs."""
    model = model_for(params, fidelity, terms)
    res = velocity_residual(model)
    x_br = ca.SX.sym("x_br")
    nu = ca.SX.sym("nu", 3)
    q = ca.SX.sym("q", 2)  # theta_end, f
    p = ca.SX.sym("p", NP)
    alpha = alpha_from_theta_end(q[0], x_br, params)
    g = res(nu, ca.vertcat(q[1], x_br, alpha), p)
    G = ca.Function("g", [nu, ca.vertcat(x_br, q, p)], [g])
    newton = ca.rootfinder("kb_bp_steady", "newton", G, {"abstol": 1e-13, "max_iter": 40, "error_on_fail": False,
                                                           "show_eval_warnings": False})
    residual = ca.Function("kb_bp_residual", [nu, x_br, q, p], [g])
    scale = ca.SX.sym("scale")
    u, v, r = nu[0], nu[1], nu[2]
    w = ca.vertcat(x_br, nu)
    solvers = {}
    # Radius squared: the same minimiser as the radius, without the square root's kink.
    for name, cost in (("turn-radius", (u ** 2 + v ** 2) / r ** 2), ("yaw-rate", -r)):
        nlp = {"x": w, "p": ca.vertcat(q, p, scale), "f": cost * scale, "g": g}
        solvers[name] = ca.nlpsol(f"kb_bp_{name.replace('-', '_')}_nlp", "ipopt", nlp, _IPOPT_OPTS)
    return newton, residual, solvers


@functools.cache
def _continuation(params: VesselParams, fidelity: str, terms, n: int):
    """Newton chained over n grid points (each solve starts from the previous one), and the mapped residual."""
    newton, residual, _ = _turn_functions(params, fidelity, terms)
    return newton.mapaccum(n), residual.map(n)


def _steady_grid(params, x_grid, theta_end_rad, f_hz, fidelity, terms) -> np.ndarray:
    """Steady (u, v, r) at each x_br of the grid (shape (n, 3); NaN where none is found).

    The vessel is settled from rest (:func:`kbctrl.sim.steady.steady_state`) at an
    anchor point, the grid point of the largest hovering yaw moment of the
    model, then Newton continues from it towards both ends, each point starting
    from its neighbour's solution, in one chained call per direction. Where
    continuation loses the solution (a residual above tolerance), that point is
    settled afresh and continuation resumes from it. The anchor is where the fin
    turns the vessel hardest, never where its lever vanishes (x_br = 2 l_te in
    the paper fidelity, l_te with the coupled ``segment`` term): there M_yaw = 0,
    a paper-fidelity turn has r = 0 and Newton's Jacobian is singular (quadratic
    yaw damping has zero slope at r = 0).
    """
    p = param_vector(params)
    n = len(x_grid)
    nus = np.full((n, 3), np.nan)
    hover = np.sign(f_hz) * yaw_moment(params, x_grid, theta_end_rad, f_hz, 0.0, 0.0, fidelity, terms)
    anchor = int(np.argmax(hover))
    up = list(range(anchor, n))
    down = list(range(anchor, -1, -1))
    for order in (up, down):
        k = 0
        while k < len(order):
            i = order[k]
            if np.isnan(nus[i, 0]):
                nus[i] = _settled(params, float(x_grid[i]), theta_end_rad, f_hz, fidelity, terms)
            if np.isnan(nus[i, 0]):
                k += 1
                continue
            rest = order[k + 1:]
            if not rest:
                break
            chain, residual = _continuation(params, fidelity, terms, len(rest))
            xq = np.vstack([x_grid[rest], np.full(len(rest), theta_end_rad), np.full(len(rest), f_hz),
                            np.tile(p.reshape(-1, 1), (1, len(rest)))])
            cand = np.asarray(chain(nus[i], xq))
            err = np.abs(np.asarray(residual(cand, xq[0:1], xq[1:3], xq[3:]))).max(axis=0)
            good = np.isfinite(err) & (err <= _NEWTON_TOL)
            n_good = len(rest) if good.all() else int(np.argmin(good))
            nus[rest[:n_good]] = cand[:, :n_good].T
            k += 1 + n_good
    return nus


def _settled(params, x_br, theta_end_rad, f_hz, fidelity, terms) -> np.ndarray:
    a = (f_hz, x_br, float(alpha_from_theta_end(theta_end_rad, x_br, params)))
    try:
        st = steady_state(params, a, fidelity, terms, tol=_NEWTON_TOL)
    except SteadyStateError:
        return np.full(3, np.nan)
    return np.array([st.u, st.v, st.r])


def _turn_values(objective: str, nus: np.ndarray) -> np.ndarray:
    """The objective's value (radius in m or yaw rate in rad/s) for steady states (n, 3)."""
    u, v, r = nus.T
    if objective == "turn-radius":
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(r > 0, np.hypot(u, v) / np.where(r > 0, r, 1.0), np.inf)
    return r


# --------------------------------------------------------------------------- the optimiser

@dataclass(frozen=True)
class BreakpointResult:
    """The best breaking point for one objective, with the best ray next to it."""

    objective: str
    theta_end_rad: float
    f_hz: float
    flow: str
    """"hover", "cruise" or "surge" for the yaw moment; "steady-turn" for the turning objectives."""
    u_m_s: float
    """Surge speed: the flow state for the yaw moment, the steady value at the optimum for turns."""
    v_m_s: float
    r_rad_s: float
    x_br_m: float
    alpha_rad: float
    value: float
    best_ray_index: int
    """k of the best ray, x_br = k L_fin / 15."""
    best_ray_m: float
    best_ray_value: float
    l_fin_m: float
    solver_status: str
    grid_x_br_m: np.ndarray = field(repr=False)
    grid_values: np.ndarray = field(repr=False)
    """The objective on the bracketing grid (NaN where no steady state was found)."""

    @property
    def unit(self) -> str:
        return UNITS[self.objective]

    @property
    def xbr_frac(self) -> float:
        return self.x_br_m / self.l_fin_m

    @property
    def best_ray_frac(self) -> float:
        return self.best_ray_m / self.l_fin_m

    def as_dict(self) -> dict:
        """The JSON record. The first six keys are the public interface (issue 3); keep them stable."""
        return {
            "xbr_opt_m": self.x_br_m,
            "xbr_opt_frac": self.xbr_frac,
            "objective": self.objective,
            "value": self.value,
            "best_ray_frac": self.best_ray_frac,
            "best_ray_value": self.best_ray_value,
            "unit": self.unit,
            "best_ray_index": self.best_ray_index,
            "best_ray_m": self.best_ray_m,
            "theta_end_deg": math.degrees(self.theta_end_rad),
            "f_hz": self.f_hz,
            "flow": self.flow,
            "u_m_s": self.u_m_s,
            "v_m_s": self.v_m_s,
            "r_rad_s": self.r_rad_s,
            "alpha_deg": math.degrees(self.alpha_rad),
            "l_fin_m": self.l_fin_m,
            "solver_status": self.solver_status,
        }

    def to_json(self, path) -> object:
        return write_json(path, self.as_dict())


def optimise_breakpoint(params: VesselParams, theta_end_rad: float, f_hz: float = 2.0,
                        objective: str = "yaw-moment", flow: str | tuple[float, float] = "hover",
                        fidelity: str = "paper", terms: CoupledTerms | None = None,
                        n_per_ray: int = N_PER_RAY) -> BreakpointResult:
    """The globally best breaking point x_br in (0, L_fin] for ``objective``.

    Parameters
    ----------
    params : VesselParams
    theta_end_rad : float
        Mean deflection of the last ray, in (0, pi/2) rad; alpha follows from x_br.
    f_hz : float
        Wave frequency (Hz); non-zero for the yaw moment, positive for the turning objectives.
    objective : {"yaw-moment", "turn-radius", "yaw-rate"}
    flow : "hover", "cruise" or (u, v)
        The body velocity (m/s) at which the yaw moment is taken (r = 0). Only for "yaw-moment".
    fidelity, terms :
        As in :func:`kbctrl.model.build_model`.
    n_per_ray : int
        Bracketing grid points per ray gap (see the module docstring).

    Returns
    -------
    BreakpointResult
        ``value`` is M_yaw (N m), the radius (m) or the yaw rate (rad/s) at the optimum.

    Raises
    ------
    UserError
        For a request outside the model's meaning (see :func:`check_request`).
    """
    check_request(params, theta_end_rad, f_hz, objective, flow)
    theta = float(theta_end_rad)
    f = float(f_hz)
    l_fin = params.l_fin_m
    n_gaps = params.n_rays - 1
    x_grid = np.arange(1, n_gaps * n_per_ray + 1) * (l_fin / (n_gaps * n_per_ray))
    ray_idx = np.arange(1, n_gaps + 1) * n_per_ray - 1   # grid indices of the ray positions
    p = param_vector(params)

    if objective == "yaw-moment":
        if flow == "hover":
            u, v, flow_name = 0.0, 0.0, "hover"
        elif flow == "cruise":
            u, v, flow_name = cruise_speed(params, f, fidelity, terms), 0.0, "cruise"
        else:
            u, v = (float(x) for x in flow)
            flow_name = "surge"
        values = yaw_moment(params, x_grid, theta, f, u, v, fidelity, terms)
        score = np.sign(f) * values
    else:
        nus = _steady_grid(params, x_grid, theta, f, fidelity, terms)
        values = _turn_values(objective, nus)
        score = -values if objective == "turn-radius" else values
        flow_name = "steady-turn"
    score = np.where(np.isfinite(score), score, -np.inf)
    if not np.any(np.isfinite(score)):
        raise SteadyStateError(f"no steady turn found anywhere on (0, L_fin] at theta_end = "
                               f"{math.degrees(theta):g} deg, f = {f:g} Hz")
    i = int(np.argmax(score))
    lo = x_grid[i - 1] if i > 0 else X_BR_MIN_FRAC * l_fin
    hi = x_grid[i + 1] if i + 1 < len(x_grid) else l_fin
    scale = 1.0 / abs(values[i]) if values[i] != 0 else 1.0

    if objective == "yaw-moment":
        solver = _yaw_moment_solver(params, fidelity, terms)
        sol = solver(x0=x_grid[i], lbx=lo, ubx=hi, p=np.r_[theta, f, u, v, p, scale])
        x_opt = float(sol["x"])
        value = float(yaw_moment(params, x_opt, theta, f, u, v, fidelity, terms))
        r = 0.0
        better = np.sign(f) * value >= score[i]
    else:
        _, residual, solvers = _turn_functions(params, fidelity, terms)
        solver = solvers[objective]
        nu0 = nus[i]
        sol = solver(x0=np.r_[x_grid[i], nu0], lbx=np.r_[lo, -np.inf, -np.inf, 1e-9],
                     ubx=np.r_[hi, np.inf, np.inf, np.inf], lbg=0, ubg=0, p=np.r_[theta, f, p, scale])
        w = np.asarray(sol["x"]).ravel()
        x_opt, nu_opt = float(w[0]), w[1:]
        ok = np.abs(np.asarray(residual(nu_opt, x_opt, np.array([theta, f]), p))).max() <= 1e-9
        value = float(_turn_values(objective, nu_opt.reshape(1, 3))[0])
        u, v, r = (float(x) for x in nu_opt)
        better = ok and (-value if objective == "turn-radius" else value) >= score[i]
    status = solver.stats()["return_status"]
    if not better:
        # The NLP did not improve on the grid (it failed, or the grid point is the optimum to
        # machine precision): report the grid's best, which is within half a grid step.
        status = f"grid ({status})"
        x_opt, value = float(x_grid[i]), float(values[i])
        if objective == "yaw-moment":
            r = 0.0
        else:
            u, v, r = (float(x) for x in nus[i])

    k_best = int(np.argmax(score[ray_idx]))
    return BreakpointResult(
        objective=objective, theta_end_rad=theta, f_hz=f, flow=flow_name, u_m_s=u, v_m_s=v, r_rad_s=r,
        x_br_m=x_opt, alpha_rad=float(alpha_from_theta_end(theta, x_opt, params)), value=value,
        best_ray_index=k_best + 1, best_ray_m=float(x_grid[ray_idx[k_best]]),
        best_ray_value=float(values[ray_idx[k_best]]), l_fin_m=l_fin, solver_status=status,
        grid_x_br_m=x_grid, grid_values=np.asarray(values, dtype=float))
