"""The Knifebot 3-DOF model in CasADi: fin forces, drag and equations of motion.

This is the one model of kbctrl. The simulator, the steady-state solver, the
linearisation, the breaking-point optimiser and the MPC all call the
``casadi.Function`` objects built here; no other module writes a force.

Signatures (all column vectors)::

    dynamics(s[6], a[3], p[NP], c[2]) -> s_dot[6]
    forces(s[6], a[3], p[NP], c[2])   -> tau[3], f1, f2
    coefficients(p[NP])               -> k, x_uu, y_vv, n_rr, n_rr_fin

with state ``s = (x, y, psi, u, v, r)`` (NED position in m, heading in rad,
body velocities in m/s and rad/s), input ``a = (f, x_br, alpha)`` (Hz, m, rad),
``p = param_vector(VesselParams)`` and the water current ``c = (c_north,
c_east)`` in m/s in the world frame. ``tau = (F_surge, F_sway, M_yaw)`` is what
the fin exerts on the body (N, N, N m).

Fidelity ``"paper"`` (the default) is shared/DESIGN.md's decoupled equations,
which reproduce the paper; it ignores ``c``. Fidelity ``"coupled"`` adds, each
switchable through :class:`CoupledTerms`: rigid-body and added-mass Coriolis and
centripetal terms in Fossen's 3-DOF form (which contain the Munk moment), the
current through the velocity relative to the water, and the fin's own yaw
damping. It is written in matrix form, independently of the paper equations,
so that the test that it reduces to them when its extra terms are off checks
two codings of the same physics.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .params import VesselParams

# Order of the parameter vector p. The dynamics read the parameters from p, so a
# compiled model serves any config and a perturbed plant needs no recompile.
P_FIELDS: tuple[str, ...] = (
    "l_hull_m", "w_hull_m", "h_hull_m", "l_fin_m", "h_fin_m", "l_te_m",
    "theta_rad", "wavelength_m", "rho_kg_m3", "c_t", "c_d_surge", "c_dc", "c_d_fin",
    "m_kg", "i_z_kg_m2", "a_surge", "a_sway", "a_yaw",
)
STATE_NAMES = ("x", "y", "psi", "u", "v", "r")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("f", "x_br", "alpha")
INPUT_UNITS = ("Hz", "m", "rad")
NX, NU, NP, NC = 6, 3, len(P_FIELDS), 2
FIDELITIES = ("paper", "coupled")


def param_vector(params: VesselParams) -> np.ndarray:
    """The numeric parameter vector ``p`` in :data:`P_FIELDS` order."""
    return np.array([float(getattr(params, name)) for name in P_FIELDS])


@dataclass(frozen=True)
class CoupledTerms:
    """Which of the coupled fidelity's additions are on."""

    coriolis: bool = True
    """Rigid-body and added-mass Coriolis/centripetal terms, including the Munk moment."""
    current: bool = True
    """Velocities relative to the water current enter thrust and drag."""
    fin_yaw_damping: bool = True
    """Cross-flow drag of the fin when the vessel yaws: N_rr,fin |r| r."""


class _P:
    """Named symbolic parameters, read from the vector p."""

    def __init__(self, p: ca.SX):
        for i, name in enumerate(P_FIELDS):
            setattr(self, name, p[i])


def _coefficients(q: _P):
    """Force constant and drag coefficients, as DESIGN.md states them."""
    k = 0.5 * q.c_t * q.rho_kg_m3 * (2 * q.h_fin_m * ca.sin(q.theta_rad))
    x_uu = 0.5 * q.rho_kg_m3 * q.c_d_surge * (ca.pi * q.h_hull_m * q.w_hull_m / 4)
    y_vv = (0.5 * q.rho_kg_m3 * q.c_dc * q.h_hull_m * q.l_hull_m
            + 0.5 * q.rho_kg_m3 * q.c_d_fin * q.h_fin_m * q.l_fin_m)
    n_rr = 0.5 * q.rho_kg_m3 * q.c_dc * q.h_hull_m * q.l_hull_m ** 4 / 32
    # Coupled fidelity only: the fin (centred on midship) in yaw cross-flow,
    # the integral of H_fin x^2 |x| over the fin's length.
    n_rr_fin = 0.5 * q.rho_kg_m3 * q.c_d_fin * q.h_fin_m * q.l_fin_m ** 4 / 32
    return k, x_uu, y_vv, n_rr, n_rr_fin


def _fin(u, v, a, q: _P):
    """Fin forces for the vessel's velocity (u, v) through the water (eqs. 4-9, signed)."""
    f, x_br, alpha = a[0], a[1], a[2]
    k = _coefficients(q)[0]
    v_wave = f * q.wavelength_m
    w1 = v_wave - u
    f1 = k * (q.l_fin_m - x_br) * w1 * ca.fabs(w1)
    w2 = v_wave - (u * ca.cos(alpha) - v * ca.sin(alpha))
    f2 = k * x_br * w2 * ca.fabs(w2)
    f_surge = f1 + f2 * ca.cos(alpha)
    f_sway = -f2 * ca.sin(alpha)
    m_yaw = f2 * ca.sin(alpha) * (q.l_te_m - x_br / 2)
    return ca.vertcat(f_surge, f_sway, m_yaw), f1, f2


def _kinematics(s):
    psi, u, v, r = s[2], s[3], s[4], s[5]
    return ca.vertcat(u * ca.cos(psi) - v * ca.sin(psi),
                      u * ca.sin(psi) + v * ca.cos(psi),
                      r)


def _relative_velocity(s, c, terms: CoupledTerms | None):
    """Body-frame velocity through the water and the current's body-frame rate of change."""
    psi, u, v, r = s[2], s[3], s[4], s[5]
    if terms is None or not terms.current:
        return u, v, ca.SX.zeros(2)
    u_c = c[0] * ca.cos(psi) + c[1] * ca.sin(psi)
    v_c = -c[0] * ca.sin(psi) + c[1] * ca.cos(psi)
    # A current constant in the world frame turns in the body frame at -r.
    nu_c_dot = ca.vertcat(r * v_c, -r * u_c)
    return u - u_c, v - v_c, nu_c_dot


def _paper_dynamics(s, a, q: _P):
    u, v, r = s[3], s[4], s[5]
    tau, _, _ = _fin(u, v, a, q)
    _, x_uu, y_vv, n_rr, _ = _coefficients(q)
    u_dot = (tau[0] - x_uu * ca.fabs(u) * u) / (q.m_kg * (1 + q.a_surge))
    v_dot = (tau[1] - y_vv * ca.fabs(v) * v) / (q.m_kg * (1 + q.a_sway))
    r_dot = (tau[2] - n_rr * ca.fabs(r) * r) / (q.i_z_kg_m2 * (1 + q.a_yaw))
    return ca.vertcat(_kinematics(s), u_dot, v_dot, r_dot)


def _coupled_dynamics(s, a, q: _P, c, terms: CoupledTerms):
    """Fossen's 3-DOF form, M_RB nu' + C_RB(nu) nu + M_A nu_r' + C_A(nu_r) nu_r + D(nu_r) nu_r = tau."""
    u, v, r = s[3], s[4], s[5]
    u_r, v_r, nu_c_dot = _relative_velocity(s, c, terms)
    nu = ca.vertcat(u, v, r)
    nu_r = ca.vertcat(u_r, v_r, r)
    m, i_z = q.m_kg, q.i_z_kg_m2
    m_u, m_v, m_r = q.a_surge * m, q.a_sway * m, q.a_yaw * i_z  # added masses, positive
    M_rb = ca.diag(ca.vertcat(m, m, i_z))
    M_a = ca.diag(ca.vertcat(m_u, m_v, m_r))
    tau, _, _ = _fin(u_r, v_r, a, q)
    _, x_uu, y_vv, n_rr, n_rr_fin = _coefficients(q)
    n_r = n_rr + (n_rr_fin if terms.fin_yaw_damping else 0)
    D = ca.diag(ca.vertcat(x_uu * ca.fabs(u_r), y_vv * ca.fabs(v_r), n_r * ca.fabs(r)))
    rhs = tau - D @ nu_r
    if terms.coriolis:
        C_rb = ca.vertcat(ca.horzcat(0, 0, -m * v),
                          ca.horzcat(0, 0, m * u),
                          ca.horzcat(m * v, -m * u, 0))
        C_a = ca.vertcat(ca.horzcat(0, 0, -m_v * v_r),
                         ca.horzcat(0, 0, m_u * u_r),
                         ca.horzcat(m_v * v_r, -m_u * u_r, 0))  # (m_v - m_u) u_r v_r: the Munk moment
        rhs = rhs - C_rb @ nu - C_a @ nu_r
    # nu_r' = nu' - nu_c', so M_A nu_r' = M_A nu' - M_A nu_c'.
    rhs = rhs + M_a @ ca.vertcat(nu_c_dot, 0)
    nu_dot = ca.solve(M_rb + M_a, rhs)  # diagonal: exact division
    return ca.vertcat(_kinematics(s), nu_dot)


@dataclass(frozen=True)
class Model:
    """The CasADi Functions of one fidelity of the Knifebot model."""

    fidelity: str
    terms: CoupledTerms | None
    dynamics: ca.Function
    forces: ca.Function
    coefficients: ca.Function

    @property
    def key(self) -> str:
        """A short name that identifies the model's structure (for caches)."""
        if self.terms is None:
            return self.fidelity
        t = self.terms
        return f"coupled-c{int(t.coriolis)}w{int(t.current)}d{int(t.fin_yaw_damping)}"


@functools.lru_cache(maxsize=None)
def build_model(fidelity: str = "paper", terms: CoupledTerms | None = None) -> Model:
    """Build the model's Functions for ``fidelity`` ("paper" or "coupled").

    ``terms`` selects the coupled fidelity's additions (all on by default) and
    must be None for the paper fidelity.
    """
    if fidelity not in FIDELITIES:
        raise ValueError(f"unknown fidelity {fidelity!r}: expected one of {', '.join(FIDELITIES)}")
    if fidelity == "paper" and terms is not None:
        raise ValueError("the paper fidelity has no coupled terms to switch")
    if fidelity == "coupled" and terms is None:
        terms = CoupledTerms()
    s = ca.SX.sym("s", NX)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    c = ca.SX.sym("c", NC)
    q = _P(p)
    if fidelity == "paper":
        s_dot = _paper_dynamics(s, a, q)
        u_r, v_r = s[3], s[4]
    else:
        s_dot = _coupled_dynamics(s, a, q, c, terms)
        u_r, v_r, _ = _relative_velocity(s, c, terms)
    tau, f1, f2 = _fin(u_r, v_r, a, q)
    dynamics = ca.Function("kb_dynamics_" + fidelity, [s, a, p, c], [s_dot],
                           ["s", "a", "p", "c"], ["s_dot"])
    forces = ca.Function("kb_forces_" + fidelity, [s, a, p, c], [tau, f1, f2],
                         ["s", "a", "p", "c"], ["tau", "f1", "f2"])
    coefficients = ca.Function("kb_coefficients", [p], list(_coefficients(q)),
                               ["p"], ["k", "x_uu", "y_vv", "n_rr", "n_rr_fin"])
    return Model(fidelity, terms, dynamics, forces, coefficients)


def power_function(params: VesselParams) -> ca.Function:
    """Electrical power P(f) in W, linear in |f| through DESIGN.md's table.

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
