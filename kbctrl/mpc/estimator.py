"""State estimation: an extended Kalman filter on the one CasADi model, exact Jacobians.

The filter runs at the MPC's sample time. Its process model is the vessel's
model integrated over one sample (RK4 in substeps) with the input the MPC
applied; its Jacobian comes from CasADi, not from finite differences. With
``estimate_current`` the state is augmented with the water current (north,
east) as a random walk: the offset-free formulation, in which any steady
disagreement between the predicted and the measured motion is explained as a
current, and the MPC predicts with that estimate. Measurements are the
position fix, the heading and the yaw rate (kbctrl.sim.disturbance.Sensor); the
heading innovation is wrapped with ``ssa``.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from kbctrl.model.dynamics import NC, NP, NU, NX, CoupledTerms, Tables, build_model, param_vector, tables_of
from kbctrl.model.geometry import ssa
from kbctrl.model.integrators import rk4_step
from kbctrl.model.params import VesselParams

H_ROWS = (0, 1, 2, 5)  # measured states: x, y, psi, r


@dataclass(frozen=True)
class EKFTuning:
    """Process noise per sample (standard deviations) and the initial uncertainty.

    Sized so that the six-state filter stays consistent (mean NIS near 4, the
    number of measurements) when an unmodelled 0.05 m/s current pushes the
    vessel; the augmented filter then sees NIS near 3.
    """

    q_position_m: float = 0.01
    q_heading_rad: float = 0.002
    q_velocity_m_s: float = 0.01
    q_yaw_rate_rad_s: float = 0.005
    q_current_m_s: float = 0.002
    """Random walk of the current per sample: lets the estimate follow a shear layer in ~10 s."""
    p0_velocity_m_s: float = 0.02
    p0_current_m_s: float = 0.1


@functools.cache
def _process(fidelity: str, terms: CoupledTerms | None, tables: Tables, dt_s: float,
             estimate_current: bool) -> ca.Function:
    model = build_model(fidelity, terms, tables)
    step = rk4_step(model, dt_s, n_sub=5)
    nx = NX + (NC if estimate_current else 0)
    x = ca.SX.sym("x", nx)
    a = ca.SX.sym("a", NU)
    p = ca.SX.sym("p", NP)
    c = x[NX:] if estimate_current else ca.DM.zeros(NC)
    x_next = ca.vertcat(step(x[:NX], a, p, c), x[NX:])
    return ca.Function("kb_ekf_process", [x, a, p], [x_next, ca.jacobian(x_next, x)], ["x", "a", "p"], ["x_next", "F"])


class EKFObserver:
    """The MPC's view of the vessel: a filtered estimate from noisy measurements.

    ``estimate(t, s_true, c_true)`` measures the true state through the sensor,
    runs the filter's prediction (with the last applied input) and update, and
    returns the estimated state and current; ``applied(a)`` records the input.
    """

    def __init__(self, params: VesselParams, dt_s: float, sensor, estimate_current: bool,
                 fidelity: str = "paper", terms: CoupledTerms | None = None, tuning: EKFTuning = EKFTuning(),
                 current_prior=(0.0, 0.0)):
        self.sensor = sensor
        self.estimate_current = estimate_current
        self.kind = "ekf-current" if estimate_current else "ekf"
        self.process = _process(fidelity, terms, tables_of(params), dt_s, estimate_current)
        self.p = param_vector(params)
        self.n = NX + (NC if estimate_current else 0)
        t = tuning
        q = [t.q_position_m, t.q_position_m, t.q_heading_rad, t.q_velocity_m_s, t.q_velocity_m_s, t.q_yaw_rate_rad_s]
        if estimate_current:
            q += [t.q_current_m_s, t.q_current_m_s]
        self.Q = np.diag(np.square(q))
        self.R = np.diag(np.square(np.maximum(sensor.sigma, 1e-6)))
        self.H = np.zeros((len(H_ROWS), self.n))
        self.H[np.arange(len(H_ROWS)), H_ROWS] = 1.0
        self.tuning = tuning
        self.current_prior = np.asarray(current_prior, dtype=float).reshape(NC)
        """The current (north, east, m/s) the filter starts from; its p0_current_m_s is the spread about it."""
        self.x: np.ndarray | None = None
        self.P: np.ndarray | None = None
        self.a: np.ndarray | None = None
        self.log: dict[str, list] = {"t": [], "s_err": [], "c_err": [], "c_hat": [], "c_true": [], "nis": []}

    def applied(self, a: np.ndarray) -> None:
        self.a = np.asarray(a, dtype=float)

    @property
    def position_sigma_m(self) -> float:
        """The standard deviation of its position estimate (m, the larger of north and east): from
        its covariance, or before the first fix that fix's own, which the filter starts from."""
        if self.P is None:
            return float(max(self.sensor.sigma[0], self.sensor.sigma[1], 1e-6))
        return float(np.sqrt(max(self.P[0, 0], self.P[1, 1])))

    def estimate(self, t: float, s_true: np.ndarray, c_true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        y = self.sensor.measure(s_true)
        if self.x is None:
            # The run starts at rest: position, heading and yaw rate from the first fix.
            self.x = np.zeros(self.n)
            self.x[[0, 1, 2, 5]] = y
            if self.estimate_current:
                self.x[NX:] = self.current_prior
            p0 = np.r_[self.sensor.sigma[:3], self.tuning.p0_velocity_m_s, self.tuning.p0_velocity_m_s,
                       self.sensor.sigma[3], [self.tuning.p0_current_m_s] * (self.n - NX)]
            self.P = np.diag(np.square(np.maximum(p0, 1e-6)))
        else:
            assert self.P is not None and self.a is not None  # set by the first call and by applied()
            x_pred, F_dm = self.process(self.x, self.a, self.p)
            self.x = np.asarray(x_pred).ravel()
            F = np.asarray(F_dm)
            P = F @ self.P @ F.T + self.Q
            innovation = y - self.H @ self.x
            innovation[2] = ssa(innovation[2])
            S = self.H @ P @ self.H.T + self.R
            K = np.linalg.solve(S, self.H @ P).T
            self.x = self.x + K @ innovation
            I_KH = np.eye(self.n) - K @ self.H
            self.P = I_KH @ P @ I_KH.T + K @ self.R @ K.T  # Joseph form: stays symmetric and PSD
            self.log["nis"].append(float(innovation @ np.linalg.solve(S, innovation)))
        s_hat = self.x[:NX].copy()
        c_hat = self.x[NX:].copy() if self.estimate_current else np.zeros(NC)
        err = s_hat - s_true
        err[2] = ssa(err[2])
        self.log["t"].append(t)
        self.log["s_err"].append(err)
        self.log["c_hat"].append(c_hat)
        self.log["c_true"].append(np.asarray(c_true, dtype=float))
        self.log["c_err"].append(c_hat - c_true)
        return s_hat, c_hat

    def report(self, settle_s: float = 60.0) -> dict:
        """RMS estimation errors after ``settle_s`` and when the current estimate converged."""
        t = np.asarray(self.log["t"])
        s_err = np.asarray(self.log["s_err"])
        c_err = np.linalg.norm(np.asarray(self.log["c_err"]), axis=1)
        late = t >= min(settle_s, t[-1])
        out = {
            "kind": self.kind,
            "position_rms_m": float(np.sqrt(np.mean(np.sum(s_err[late, :2] ** 2, axis=1)))),
            "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(s_err[late, 2] ** 2)))),
            "surge_rms_m_s": float(np.sqrt(np.mean(s_err[late, 3] ** 2))),
            "yaw_rate_rms_deg_s": float(np.degrees(np.sqrt(np.mean(s_err[late, 5] ** 2)))),
            "nis_mean": float(np.mean(self.log["nis"])) if self.log["nis"] else None,
            "settle_s": settle_s,
        }
        if self.estimate_current:
            out["current_rms_m_s"] = float(np.sqrt(np.mean(c_err[late] ** 2)))
            out["current_final_error_m_s"] = float(c_err[-1])
            out["current_final_estimate"] = np.asarray(self.log["c_hat"][-1]).tolist()
            above = np.flatnonzero(c_err > 0.02)
            out["current_converged_s"] = float(t[above[-1] + 1]) if above.size and above[-1] + 1 < len(t) \
                else (float(t[0]) if not above.size else None)
        return out
