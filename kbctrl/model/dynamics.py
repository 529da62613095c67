"""The Knifebot 3-DOF model in CasADi: fin forces, hydrodynamics and equations of motion.

This is the one model of kbctrl. The simulator, the steady-state solver, the
linearisation, the breaking-point optimiser, the estimator and the MPC all call
the ``casadi.Function`` objects built here; no other module writes a force.
docs/model.md states every equation below with its source.

Signatures (all column vectors)::

    dynamics(s[6], a[3], p[NP], c[2]) -> s_dot[6]
    forces(s[6], a[3], p[NP], c[2])   -> tau[3], f1, f2
    coefficients(p[NP])               -> k, x_uu, y_vv, n_rr, n_rr_fin, m22_fin

with state ``s = (x, y, psi, u, v, r)`` (NED position in m, heading in rad,
body velocities over ground in m/s and rad/s), input ``a = (f, x_br, alpha)``
(Hz, m, rad), ``p = param_vector(VesselParams)`` and a uniform water current
``c = (c_north, c_east)`` in m/s in the world frame. ``tau = (F_surge, F_sway,
M_yaw)`` is what the fin's thrust exerts on the body (N, N, N m).

Both fidelities are written for the velocity through the water ``nu_r = nu -
nu_c``: the forces depend on ``nu_r`` only, and a current constant in the world
turns in the body frame at ``-r``, so ``nu' = nu_r' + nu_c'`` with ``nu_c' = (r
v_c, -r u_c, 0)``. A uniform current therefore never changes the motion through
the water: the ground track is the water track plus ``c t``, in every fidelity
and for every combination of terms.

Fidelity ``"paper"`` (the default) is the paper's decoupled equations::

    m (1 + a_surge) u_r' = F_surge - X_uu |u_r| u_r
    m (1 + a_sway)  v_r' = F_sway  - Y_vv |v_r| v_r
    I_z (1 + a_yaw) r'   = M_yaw   - N_rr |r| r

Fidelity ``"coupled"`` is Fossen's 3-DOF form in matrix form, written
independently of the paper equations::

    (M_RB + M_A) nu_r' + C_RB(nu_r) nu_r + C_A(nu_r) nu_r + D(nu_r) = tau(nu_r) + tau_lift(nu_r)

with each addition switchable through :class:`CoupledTerms`; with every term
off it equals the paper fidelity (tested), which checks two codings of one
physics.
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from kbctrl.model.params import CoefficientTable, VesselParams

# Order of the parameter vector p. The dynamics read the parameters from p, so a
# compiled model serves any config and a perturbed plant needs no recompile.
P_FIELDS: tuple[str, ...] = (
    "l_hull_m", "w_hull_m", "h_hull_m", "l_fin_m", "h_fin_m", "l_te_m",
    "theta_rad", "wavelength_m", "rho_kg_m3", "c_t", "c_d_surge", "c_dc", "c_d_fin",
    "m_kg", "i_z_kg_m2", "a_surge", "a_sway", "a_yaw", "k_munk", "k_lift",
)
STATE_NAMES = ("x", "y", "psi", "u", "v", "r")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("f", "x_br", "alpha")
INPUT_UNITS = ("Hz", "m", "rad")
NX, NU, NP, NC = 6, 3, len(P_FIELDS), 2
FIDELITIES = ("paper", "coupled")

# Gauss-Legendre nodes per panel of the cross-flow strip integral. Each body is
# split at midship into two panels, so pure sway and pure yaw are integrated
# exactly (the integrands are polynomials there); combined sway and yaw move the
# kink of w|w| into a panel, where 6 nodes keep the error below 1e-3 (tested).
_GAUSS_NODES = 6


def param_vector(params: VesselParams) -> np.ndarray:
    """The numeric parameter vector ``p`` in :data:`P_FIELDS` order."""
    return np.array([float(getattr(params, name)) for name in P_FIELDS])


@dataclass(frozen=True)
class CoupledTerms:
    """Which of the coupled fidelity's additions to the paper model are on.

    With all five off the coupled fidelity equals the paper fidelity.
    """

    coriolis: bool = True
    """Rigid-body and added-mass Coriolis and centripetal terms C_RB, C_A (with the Munk moment)."""
    munk_reduction: bool = True
    """The Munk moment times ``k_munk`` for viscous effects (off: the full potential-flow moment)."""
    lift: bool = True
    """The fin as a low-aspect-ratio lifting surface on the keel: slender-body Y_uv, Y_ur, N_uv, N_ur."""
    crossflow: bool = True
    """Cross-flow drag integrated in strips over hull and fin, in place of Y_vv |v| v and N_rr |r| r."""
    segment: bool = True
    """The trailing segment's inflow includes the yaw rate, and its thrust acts along its own line."""

    @property
    def key(self) -> str:
        return "".join(str(int(getattr(self, f))) for f in TERM_NAMES)


TERM_NAMES: tuple[str, ...] = ("coriolis", "munk_reduction", "lift", "crossflow", "segment")
NO_TERMS = CoupledTerms(False, False, False, False, False)


class _P:
    """Named symbolic parameters, read from the vector p."""

    def __init__(self, p: ca.SX):
        for i, name in enumerate(P_FIELDS):
            setattr(self, name, p[i])

    if TYPE_CHECKING:  # the attributes are set from P_FIELDS above; tell the type checker what they are
        def __getattr__(self, name: str) -> ca.SX: ...


def _pchip(table: CoefficientTable, x):
    """The table's monotone cubic (PCHIP) interpolant at ``x``, held constant outside its range.

    PCHIP is C1 and does not overshoot measured points, so the MPC's derivatives
    exist and the coefficient never leaves the measured range.
    """
    from scipy.interpolate import PchipInterpolator

    knots = np.asarray(table.x)
    coef = PchipInterpolator(knots, np.asarray(table.y)).c  # (4, n - 1), in (x - knot_i)
    xc = ca.fmin(ca.fmax(x, float(knots[0])), float(knots[-1]))
    value = 0
    for i in range(len(knots) - 2, -1, -1):
        t = xc - float(knots[i])
        poly = ((float(coef[0, i]) * t + float(coef[1, i])) * t + float(coef[2, i])) * t + float(coef[3, i])
        value = poly if i == len(knots) - 2 else ca.if_else(xc < float(knots[i + 1]), poly, value)
    return value


@dataclass(frozen=True)
class Tables:
    """Optional measured coefficient tables: C_t against V_wave / L_fin, C_D,surge against Re.

    ``None`` entries mean the constant of the parameter vector. A table enters
    scaled by ``p / nominal``: the parameter vector's value over the config's
    ``value``, so a perturbed plant or a fit scales the whole table.
    """

    c_t: CoefficientTable | None = None
    c_d_surge: CoefficientTable | None = None

    @property
    def key(self) -> str:
        if self.c_t is None and self.c_d_surge is None:
            return ""
        digest = hashlib.sha1(repr([(t.x, t.y, t.nominal, t.nu_m2_s) if t else None
                                    for t in (self.c_t, self.c_d_surge)]).encode()).hexdigest()
        return "-t" + digest[:8]


def tables_of(params: VesselParams) -> Tables:
    """The coefficient tables a config asks for (empty when every coefficient is constant)."""
    return Tables(params.c_t_table, params.c_d_surge_table)


def _c_t(q: _P, tables: Tables, v_wave):
    if tables.c_t is None:
        return q.c_t
    return q.c_t / tables.c_t.nominal * _pchip(tables.c_t, ca.fabs(v_wave) / q.l_fin_m)


def _c_d_surge(q: _P, tables: Tables, u_r):
    t = tables.c_d_surge
    if t is None:
        return q.c_d_surge
    # Interpolated in log10(Re): the towing-tank data span a decade and more.
    reynolds = ca.fmax(ca.fabs(u_r) * q.l_hull_m / t.nu_m2_s, 10 ** t.x[0])
    return q.c_d_surge / t.nominal * _pchip(t, ca.log10(reynolds))


def _coefficients(q: _P):
    """Force constant and drag coefficients at the constant C_t and C_D,surge."""
    k = 0.5 * q.c_t * q.rho_kg_m3 * (2 * q.h_fin_m * ca.sin(q.theta_rad))
    x_uu = 0.5 * q.rho_kg_m3 * q.c_d_surge * (ca.pi * q.h_hull_m * q.w_hull_m / 4)
    y_vv = (0.5 * q.rho_kg_m3 * q.c_dc * q.h_hull_m * q.l_hull_m
            + 0.5 * q.rho_kg_m3 * q.c_d_fin * q.h_fin_m * q.l_fin_m)
    n_rr = 0.5 * q.rho_kg_m3 * q.c_dc * q.h_hull_m * q.l_hull_m ** 4 / 32
    # The fin (centred on midship) in yaw cross-flow, the integral of H_fin x^2 |x|:
    # part of the coupled fidelity's strip integral, stated for reference.
    n_rr_fin = 0.5 * q.rho_kg_m3 * q.c_d_fin * q.h_fin_m * q.l_fin_m ** 4 / 32
    # Sectional sway added mass of the fin on the hull (the hull a reflection plane):
    # half that of a plate of span 2 H_fin, rho pi H_fin^2 / 2 (slender-wing theory).
    m22_fin = q.k_lift * q.rho_kg_m3 * ca.pi * q.h_fin_m ** 2 / 2
    return k, x_uu, y_vv, n_rr, n_rr_fin, m22_fin


def _fin(nu_r, a, q: _P, tables: Tables, segment: bool):
    """Thrust of the two fin segments for the velocity through the water (paper eqs. 4-9, signed).

    ``segment`` (coupled fidelity): the trailing segment's midpoint, at
    ``x = -(l_te - x_br / 2)``, moves sideways at ``v - r (l_te - x_br / 2)``, and
    its thrust acts along the segment's own mid-height line, which passes
    through the break point on the centreline: ``M = F2 sin(alpha) (l_te -
    x_br)``. Without it, the paper's lever ``l_te - x_br / 2`` and inflow ``v``.
    """
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    f, x_br, alpha = a[0], a[1], a[2]
    v_wave = f * q.wavelength_m
    k = 0.5 * _c_t(q, tables, v_wave) * q.rho_kg_m3 * (2 * q.h_fin_m * ca.sin(q.theta_rad))
    w1 = v_wave - u
    f1 = k * (q.l_fin_m - x_br) * w1 * ca.fabs(w1)
    if segment:
        v_seg, lever = v - r * (q.l_te_m - x_br / 2), q.l_te_m - x_br
    else:
        v_seg, lever = v, q.l_te_m - x_br / 2
    w2 = v_wave - (u * ca.cos(alpha) - v_seg * ca.sin(alpha))
    f2 = k * x_br * w2 * ca.fabs(w2)
    f_surge = f1 + f2 * ca.cos(alpha)
    f_sway = -f2 * ca.sin(alpha)
    m_yaw = f2 * ca.sin(alpha) * lever
    return ca.vertcat(f_surge, f_sway, m_yaw), f1, f2


def _gauss_panels(a, b, split):
    """Gauss-Legendre nodes and weights on [a, split] and [split, b] (symbolic ends)."""
    xi, wi = np.polynomial.legendre.leggauss(_GAUSS_NODES)
    nodes, weights = [], []
    for lo, hi in ((a, split), (split, b)):
        half = (hi - lo) / 2
        for x, w in zip(xi, wi):
            nodes.append(lo + half * (float(x) + 1))
            weights.append(half * float(w))
    return nodes, weights


def _crossflow(v, r, q: _P):
    """Cross-flow drag by strips: -1/2 rho int C H(x) w|w| (1, x) dx, w = v + x r, over hull and fin.

    The hull spans -L_hull/2..L_hull/2 with drag coefficient C_dc and height H_hull;
    the fin spans -l_te..L_fin - l_te with C_D,fin and H_fin. In pure sway this is
    Y_vv |v| v, and in pure yaw N_rr |r| r plus the fin's N_rr,fin |r| r.
    """
    y_cf, n_cf = 0, 0
    x_le = q.l_fin_m - q.l_te_m
    bodies = ((-q.l_hull_m / 2, q.l_hull_m / 2, 0, q.c_dc * q.h_hull_m),
              (-q.l_te_m, x_le, ca.fmin(ca.fmax(0, -q.l_te_m), x_le), q.c_d_fin * q.h_fin_m))
    for a, b, split, cd_h in bodies:
        for x, w in zip(*_gauss_panels(a, b, split)):
            ww = v + x * r
            strip = -0.5 * q.rho_kg_m3 * cd_h * ww * ca.fabs(ww) * w
            y_cf = y_cf + strip
            n_cf = n_cf + x * strip
    return y_cf, n_cf


def _fin_lift(nu_r, q: _P, m22_fin):
    """Slender-body lift of the fin on the keel, with the Kutta condition at its downstream edge.

    For a lifting surface of constant sectional added mass m22 from x_te to x_le,
    slender-body theory gives the force -|u| m22 w(x_downstream) and the moment
    -m22 (|u| x_upstream v + |u| r (x_up^2 + x_down^2) / 2): the lift is created
    where the span grows (the upstream edge) and the yaw rate adds damping. The
    upstream edge is the leading edge when swimming forward and the trailing
    edge when the wave is reversed and the vessel backs up.
    """
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    x_mid = q.l_fin_m / 2 - q.l_te_m
    half = q.l_fin_m / 2
    au = ca.fabs(u)
    y_lift = -m22_fin * (au * v + (au * x_mid - u * half) * r)
    n_lift = -m22_fin * ((au * x_mid + u * half) * v + au * r * (x_mid ** 2 + half ** 2))
    return ca.vertcat(0, y_lift, n_lift)


def _kinematics(s):
    psi, u, v, r = s[2], s[3], s[4], s[5]
    return ca.vertcat(u * ca.cos(psi) - v * ca.sin(psi),
                      u * ca.sin(psi) + v * ca.cos(psi),
                      r)


def _relative_velocity(s, c):
    """Body-frame velocity through the water, and the current's body-frame rate of change."""
    psi, u, v, r = s[2], s[3], s[4], s[5]
    u_c = c[0] * ca.cos(psi) + c[1] * ca.sin(psi)
    v_c = -c[0] * ca.sin(psi) + c[1] * ca.cos(psi)
    # A current constant in the world frame turns in the body frame at -r.
    nu_c_dot = ca.vertcat(r * v_c, -r * u_c, 0)
    return ca.vertcat(u - u_c, v - v_c, r), nu_c_dot


def _paper_acceleration(nu_r, a, q: _P, tables: Tables):
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    tau, _, _ = _fin(nu_r, a, q, tables, segment=False)
    _, _, y_vv, n_rr, _, _ = _coefficients(q)
    x_uu = 0.5 * q.rho_kg_m3 * _c_d_surge(q, tables, u) * (ca.pi * q.h_hull_m * q.w_hull_m / 4)
    u_dot = (tau[0] - x_uu * ca.fabs(u) * u) / (q.m_kg * (1 + q.a_surge))
    v_dot = (tau[1] - y_vv * ca.fabs(v) * v) / (q.m_kg * (1 + q.a_sway))
    r_dot = (tau[2] - n_rr * ca.fabs(r) * r) / (q.i_z_kg_m2 * (1 + q.a_yaw))
    return ca.vertcat(u_dot, v_dot, r_dot)


def _coupled_acceleration(nu_r, a, q: _P, tables: Tables, terms: CoupledTerms):
    """(M_RB + M_A) nu_r' = tau + tau_lift - C_RB(nu_r) nu_r - C_A(nu_r) nu_r - D(nu_r)."""
    u, v, r = nu_r[0], nu_r[1], nu_r[2]
    m, i_z = q.m_kg, q.i_z_kg_m2
    m_u, m_v, m_r = q.a_surge * m, q.a_sway * m, q.a_yaw * i_z  # added masses, positive
    M_rb = ca.diag(ca.vertcat(m, m, i_z))
    M_a = ca.diag(ca.vertcat(m_u, m_v, m_r))
    tau, _, _ = _fin(nu_r, a, q, tables, terms.segment)
    _, _, y_vv, n_rr, _, m22_fin = _coefficients(q)
    x_uu = 0.5 * q.rho_kg_m3 * _c_d_surge(q, tables, u) * (ca.pi * q.h_hull_m * q.w_hull_m / 4)
    if terms.crossflow:
        y_d, n_d = _crossflow(v, r, q)
        damping = ca.vertcat(x_uu * ca.fabs(u) * u, -y_d, -n_d)
    else:
        damping = ca.vertcat(x_uu * ca.fabs(u) * u, y_vv * ca.fabs(v) * v, n_rr * ca.fabs(r) * r)
    rhs = tau - damping
    if terms.lift:
        rhs = rhs + _fin_lift(nu_r, q, m22_fin)
    if terms.coriolis:
        k_munk = q.k_munk if terms.munk_reduction else 1
        C_rb = ca.vertcat(ca.horzcat(0, 0, -m * v),
                          ca.horzcat(0, 0, m * u),
                          ca.horzcat(m * v, -m * u, 0))
        # The yaw row of C_A nu_r is the Munk moment (m_v - m_u) u v, reduced by k_munk.
        C_a = ca.vertcat(ca.horzcat(0, 0, -m_v * v),
                         ca.horzcat(0, 0, m_u * u),
                         ca.horzcat(k_munk * m_v * v, -k_munk * m_u * u, 0))
        rhs = rhs - C_rb @ nu_r - C_a @ nu_r
    return ca.solve(M_rb + M_a, rhs)  # diagonal: exact division


@dataclass(frozen=True)
class Model:
    """The CasADi Functions of one fidelity of the Knifebot model."""

    fidelity: str
    terms: CoupledTerms | None
    dynamics: ca.Function
    forces: ca.Function
    coefficients: ca.Function
    tables: Tables = Tables()

    @property
    def key(self) -> str:
        """A short name that identifies the model's structure (for caches)."""
        base = self.fidelity if self.terms is None else f"coupled-{self.terms.key}"
        return base + self.tables.key


@functools.cache
def build_model(fidelity: str = "paper", terms: CoupledTerms | None = None,
                tables: Tables | None = None) -> Model:
    """Build the model's CasADi Functions (cached: one build per structure).

    Parameters
    ----------
    fidelity : {"paper", "coupled"}
        The paper's decoupled equations, or Fossen's coupled form (docs/model.md).
    terms : CoupledTerms, optional
        The coupled fidelity's additions (all on by default); must be None for "paper".
    tables : Tables, optional
        Measured coefficient tables (from :func:`tables_of`); default the constants.

    Returns
    -------
    Model
        ``dynamics(s[6], a[3], p[NP], c[2]) -> s_dot``, ``forces`` and ``coefficients``.

    Raises
    ------
    ValueError
        For an unknown fidelity, or terms given to the paper fidelity.
    """
    if fidelity not in FIDELITIES:
        raise ValueError(f"unknown fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    if fidelity == "paper" and terms is not None:
        raise ValueError("the paper fidelity has no coupled terms to switch")
    if fidelity == "coupled" and terms is None:
        terms = CoupledTerms()
    tables = tables or Tables()
    s = ca.SX.sym("s", NX)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    c = ca.SX.sym("c", NC)
    q = _P(p)
    nu_r, nu_c_dot = _relative_velocity(s, c)
    if fidelity == "paper":
        nu_r_dot = _paper_acceleration(nu_r, a, q, tables)
    else:
        assert terms is not None  # set above for the coupled fidelity
        nu_r_dot = _coupled_acceleration(nu_r, a, q, tables, terms)
    s_dot = ca.vertcat(_kinematics(s), nu_r_dot + nu_c_dot)
    tau, f1, f2 = _fin(nu_r, a, q, tables, terms is not None and terms.segment)
    tag = fidelity if terms is None else f"coupled_{terms.key}"
    dynamics = ca.Function("kb_dynamics_" + tag, [s, a, p, c], [s_dot],
                           ["s", "a", "p", "c"], ["s_dot"])
    forces = ca.Function("kb_forces_" + tag, [s, a, p, c], [tau, f1, f2],
                         ["s", "a", "p", "c"], ["tau", "f1", "f2"])
    coefficients = ca.Function("kb_coefficients", [p], list(_coefficients(q)),
                               ["p"], ["k", "x_uu", "y_vv", "n_rr", "n_rr_fin", "m22_fin"])
    return Model(fidelity, terms, dynamics, forces, coefficients, tables)


def model_for(params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> Model:
    """The model for a config: its fidelity, terms and the coefficient tables the config asks for."""
    return build_model(fidelity, terms, tables_of(params))


def power_function(params: VesselParams) -> ca.Function:
    """Electrical power P(f) in W, linear in |f| through the robot's measured table.

    The table is interpolated linearly in wavelength to the configured one, and
    (0 Hz, 0 W) is added; beyond the last frequency the last segment is extended.
    """
    f_grid, p_grid = params.power_curve()
    table = ca.interpolant("kb_power_table", "linear", [f_grid.tolist()], p_grid.tolist())
    slope = (p_grid[-1] - p_grid[-2]) / (f_grid[-1] - f_grid[-2])
    f = ca.MX.sym("f")
    af = ca.fabs(f)
    power = table(ca.fmin(af, f_grid[-1])) + slope * ca.fmax(af - f_grid[-1], 0)
    return ca.Function("kb_power", [f], [power], ["f"], ["power_w"])


__all__ = ["P_FIELDS", "STATE_NAMES", "STATE_UNITS", "INPUT_NAMES", "INPUT_UNITS", "NX", "NU", "NP", "NC",
           "FIDELITIES", "TERM_NAMES", "NO_TERMS", "CoupledTerms", "Tables", "Model", "build_model", "model_for",
           "tables_of", "param_vector", "power_function"]
