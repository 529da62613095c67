"""Nonlinear MPC of the Knifebot: f, x_br and alpha chosen at every stage.

The optimal control problem, in the order of its maths:

* variables: per stage k the augmented state ``z_k = (s_k, a_{k-1})`` (the six
  states and the input applied before, so that rate terms stay local to a
  stage), the input ``a_k = (f, x_br, alpha)`` and two slacks of the coupling;
* dynamics (multiple shooting): ``s_{k+1} = RK4(s_k, a_k)`` on the one model of
  kbctrl.model, ``a_prev_{k+1} = a_k``; ``z_0`` equals the measured state;
* bounds: ``f_min <= f <= f_max``, ``0 <= x_br <= L_fin``, ``|alpha| <= alpha_max``;
  rate limits ``|a_k - a_{k-1}| <= rate dt``; the actuator coupling
  ``x_br |tan alpha| <= h_ref sin(theta_end,max)``, written as
  ``+-x_br sin(alpha) - C cos(alpha) <= slack`` (smooth, and exact for |alpha| < 90 deg), softened
  with an exact L1 penalty because its linearisation can exclude the previous
  input; the applied input is projected onto the exact constraints;
* cost: least squares of stage residuals (cross-track error, heading against
  the guidance reference as a chordal unit-vector difference, surge speed,
  input regularisation and input rates), so Gauss-Newton gives the Hessian.

Path following: the references are line-of-sight on the predicted positions
(kbctrl.mpc.guidance), chosen over a contouring formulation with a progress
variable because LOS needs no extra state, has one tuning length (the
lookahead), and keeps every stage's cost a function of that stage alone.

Two solvers share the problem:

* ``rti`` (default): one SQP real-time iteration per sample. The QP's matrices
  come from one compiled CasADi Function whose outputs are the nonzeros in
  OSQP's CSC order, so OSQP is set up once and its matrices are updated in
  place, warm-started from the previous solution. A Levenberg-Marquardt term
  on the inputs' step (``rti_step_damping``) stands in for the line search a
  full-step SQP lacks: it leaves the converged solution as it is.
* ``ipopt``: the full NLP solved to convergence (exact Hessian), warm-started
  from the shifted plan: the reference for quality and the benchmark.

With ``rays=True`` the breaking point is kept on the robot's rays
``k L_fin / 15``: each sample's QP is solved with x_br continuous (relaxation),
and the applied x_br is rounded to the nearest ray reachable within its rate
limit, after which alpha is re-projected onto the coupling at that ray.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from kbctrl.errors import ConfigError, UserError
from kbctrl.model.codegen import Native
from kbctrl.model.config import check_keys, number, read_yaml
from kbctrl.model.dynamics import NC, NP, NU, NX, CoupledTerms, model_for, param_vector
from kbctrl.model.fin import coupling_excess, ray_positions
from kbctrl.model.integrators import rk4_step
from kbctrl.model.params import VesselParams
from kbctrl.mpc import guidance as G
from kbctrl.mpc.progress import RULES, FollowsProgress, WaypointProgress
from kbctrl.mpc.qp import (
    HPIPM_MODES,
    QP_SOLVERS,
    HPIPMBackend,
    OCPStructure,
    QPBackend,
    hpipm_blasfeo,
    hpipm_direct,
    make_qp,
)
from kbctrl.mpc.tracking import PlanGuidance
from kbctrl.plan.turning import astern_breaking_point, steers_astern, turn_limits
from kbctrl.resources import shipped
from kbctrl.sim.steady import (
    SteadyStateError,
    min_turn_radius,
    steady_state,
    tightest_turn,
    turn_in_distance_m,
    velocity_poles,
    yaw_reversal_s,
)

DEFAULT_MPC_CONFIG = shipped("mpc.yaml")
SOLVERS = ("rti", "ipopt")
NZ = NX + NU          # augmented state: s and the previous input
NS = 2                # coupling slacks per stage
PLAN_SPEED_CAP = 0.8  # share of the straight speed at f_max a plan speed beyond it is cut to


def speed_per_hz(params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> float:
    """The steady straight speed per Hz of wave (m/s/Hz): the straight speed is linear in f (and the
    same in both fidelities, whose extra terms vanish at v = r = 0)."""
    return float(steady_state(params, (1.0, 0.0, 0.0), fidelity, terms).u)


@functools.lru_cache(maxsize=32)
def horizon_stages(params: VesselParams, horizon: int, yaw_reversals: float, dt_s: float, speed_m_s: float,
                   alpha_max_deg: float, fidelity: str = "paper", terms: CoupledTerms | None = None) -> int:
    """The MPC's horizon in stages of ``dt_s``: ``horizon``, or enough stages to cover ``yaw_reversals``
    times the model's yaw reversal time (:func:`kbctrl.sim.steady.yaw_reversal_s`) at the wave frequency of
    the straight speed ``speed_m_s`` (the plan's), whichever is longer (cached; 0 reversals: ``horizon``).

    A controller that sees less than the time its vessel takes to stop a turn starts each reversal
    too late: the coupled fidelity's yaw runs on (8.9 s to reverse at 2.4 Hz, against the paper
    model's 3.8 s), and at the 10 s horizon it overshot the planned S-turns and lagged behind its
    plans. Where the turn cannot be reversed within the time a turn is given to settle, ``horizon``.
    """
    if yaw_reversals <= 0.0:
        return horizon
    try:
        t_s = yaw_reversal_s(params, speed_m_s / speed_per_hz(params, fidelity, terms), alpha_max_deg, fidelity, terms)
    except SteadyStateError:
        return horizon
    return max(horizon, int(math.ceil(yaw_reversals * t_s / dt_s - 1e-9)))


@functools.lru_cache(maxsize=32)
def turn_in_ratio(params: VesselParams, alpha_max_deg: float, fidelity: str = "paper",
                  terms: CoupledTerms | None = None) -> float | None:
    """The vessel's turn-in distance over its minimum turning radius (dimensionless, cached):
    :func:`kbctrl.sim.steady.turn_in_distance_m` / :func:`kbctrl.sim.steady.min_turn_radius`.

    None where the straight run at the tightest turn's breaking point is directionally unstable
    (a positive pole, :func:`kbctrl.sim.steady.velocity_poles`: the coupled fidelity): there the
    yaw does not lag the fin but runs on by itself, and what limits tracking is stopping a turn.
    """
    radius, a = tightest_turn(params, alpha_max_deg, fidelity, terms)
    poles = velocity_poles(params, steady_state(params, (a[0], a[1], 0.0), fidelity, terms), fidelity, terms)
    if poles.real.max() > 1e-9 * abs(poles.real).max():
        return None
    return turn_in_distance_m(params, alpha_max_deg, fidelity, terms, turn=a) / radius


@dataclass(frozen=True)
class MPCSettings:
    """MPC settings (configs/mpc.yaml); every field is documented there."""

    dt_s: float = 0.4
    horizon: int = 25
    horizon_yaw_reversals: float = 1.6
    rk4_substeps: int = 1
    solver: str = "rti"
    f_min_hz: float = -2.0
    f_max_hz: float = 3.0
    alpha_max_deg: float = 80.0
    rate_f_hz_s: float = 1.5
    rate_x_br_m_s: float = 0.10
    rate_alpha_deg_s: float = 60.0
    u_ref_m_s: float = 0.14
    lookahead_m: float = 2.5
    turn_margin: float = 1.15
    w_cross_track: float = 2.0
    w_heading: float = 1.0
    w_speed: float = 50.0
    w_f: float = 0.01
    w_x_br: float = 1.0
    x_br_nominal_m: float = 0.04
    x_br_reverse_m: float | str = "auto"
    w_x_br_reverse: float = 5.0
    w_alpha: float = 0.2
    w_rate_f: float = 0.5
    w_rate_x_br: float = 50.0
    w_rate_alpha: float = 1.0
    w_slack: float = 100.0
    rti_step_damping: float = 0.1
    osqp_eps: float = 1e-3
    osqp_max_iter: int = 400
    osqp_polish: bool = False
    qp_solver: str = "hpipm"
    hpipm_mode: str = "speed"
    hpipm_eps: float = 1e-6
    hpipm_hot_start: bool = True
    hpipm_preparation_eps: float = 1e-4
    qp_backoff: float = 0.01
    sqp_iterations: int = 1
    sqp_step_tol: float = 0.1
    sqp_step_stages: int = 5
    preparation_iterations: int | str = "auto"
    preparation_budget_iterations: int = 0
    rti_feedback: str = "auto"
    feedback_reprepare: bool = True
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 300
    waypoint_rule: str = "circle"
    waypoint_margin_sigma: float = 1.0
    waypoint_final_gate: bool = True
    cost_gap_every: int = 10
    guidance: str = "plan"
    plan_headings: int = 36
    plan_reverse: bool | str = "auto"
    plan_lookahead_m: float = 2.5
    plan_sample_m: float = 0.05
    plan_cusp_tolerance_m: float = 0.2
    plan_cusp_brake_m: float = 0.0
    plan_replan_distance_m: float = 0.6
    plan_abort_stages: int = 5
    plan_turn_margin: float = 1.5
    plan_turn_in: float = 2.55
    plan_reverse_speed: float = 1.0
    plan_speed_m_s: float = 0.20
    plan_approach_speed_m_s: float = 0.14
    plan_cross_track_scale: float = 2.0
    plan_in_current: bool = False
    current_prior_north_m_s: float = 0.0
    current_prior_east_m_s: float = 0.0
    current_prior_sigma_m_s: float = 0.1
    plan_pass_straight_m: float = 0.0
    plan_pass_within: float = 0.5
    plan_cusp_s: float = 1.5
    plan_current_replan_s: float = 10.0
    plan_lag_fraction: float = 0.25
    plan_lag_s: float = 8.0
    plan_cusp_replan_deg: float = 0.0
    plan_cusp_hold: bool = True
    plan_start_motion: bool = False
    plan_waypoint_focus: float = 2.0
    plan_waypoint_lookahead_m: float = 0.0
    plan_replan_on_current: bool = True
    budget_ms: float = 0.0
    f_step_hz: float = 0.0

    def plans_reverse(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> bool:
        """Whether the planner may use the reversed wave: ``plan_reverse``, with ``auto`` resolved.

        ``auto`` backs wherever the wave can be reversed (``f_min_hz < 0``); :meth:`plan_limits`
        then allows backing turns only where the model steers astern with its fin
        (:func:`kbctrl.plan.turning.steers_astern`: the paper fidelity) and backing along straight
        lines alone where it does not (the coupled fidelity, whose backing turn an unstable yaw mode
        decides).
        """
        if self.plan_reverse != "auto":
            return bool(self.plan_reverse)
        return self.f_min_hz < 0.0

    def x_br_astern(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> float:
        """The breaking point the cost draws x_br to on the plan's backing stages (m):
        ``x_br_reverse_m``, with ``auto`` resolved by :func:`kbctrl.plan.turning.astern_breaking_point`
        (``x_br_nominal_m`` where the fin steers astern at it, as in the paper fidelity; the middle of
        the rays where it does otherwise, 0.23 m on the coupled fidelity)."""
        if self.x_br_reverse_m != "auto":
            return float(self.x_br_reverse_m)
        return astern_breaking_point(params, self.f_min_hz, self.alpha_max_deg, self.x_br_nominal_m, fidelity, terms)

    def x_br_weight(self, x_br_astern_m: float) -> float:
        """The weight on x_br's regularisation on every stage: ``w_x_br``, or ``w_x_br_reverse`` where
        the breaking point astern differs from the nominal one, so that the MPC carries x_br between
        the two at each cusp (the weak ``w_x_br`` left it where the last leg had it)."""
        return self.w_x_br if x_br_astern_m == self.x_br_nominal_m else self.w_x_br_reverse

    def plan_limits(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None):
        """The planner's turning limits (:class:`kbctrl.plan.turning.TurnLimits`): the model's minimum
        radii times ``plan_turn_margin``, forwards at ``plan_speed_m_s``, backwards at
        ``plan_reverse_speed`` times the speed at f_min, backing turns as :meth:`plans_reverse` says.

        Raises
        ------
        UserError
            For a ``plan_speed_m_s`` beyond the vessel's straight speed at ``f_max_hz`` (the
            shipped settings are fitted to a slower vessel when loaded, :func:`load_mpc_settings`).
        """
        top = self.f_max_hz * speed_per_hz(params, fidelity, terms)
        if self.plan_speed_m_s > top:
            raise UserError(f"MPC settings: 'plan_speed_m_s' ({self.plan_speed_m_s:g} m/s) exceeds the {fidelity} "
                            f"model's straight speed at f_max_hz = {self.f_max_hz:g} Hz ({top:.3f} m/s)")
        limits = turn_limits(params, u_ref_m_s=self.plan_speed_m_s, f_min_hz=self.f_min_hz,
                             alpha_max_deg=self.alpha_max_deg, fidelity=fidelity, terms=terms,
                             margin=self.plan_margin(params, fidelity, terms))
        # Backing at the full reversed wave leaves no margin on f to hold the speed: plan slower.
        # Backing turns only where the fin steers them (plan_reverse auto), else backing straights.
        arcs = self.plan_reverse != "auto" or steers_astern(params, self.f_min_hz, self.alpha_max_deg, fidelity, terms)
        return dataclasses.replace(limits, v_reverse_m_s=self.plan_reverse_speed * limits.v_reverse_m_s,
                                   reverse_arcs=bool(arcs))

    def stages(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> int:
        """The horizon in stages for this model: ``horizon``, or more where ``horizon_yaw_reversals``
        asks for that many of the model's yaw reversal times (:func:`horizon_stages`)."""
        return horizon_stages(params, self.horizon, self.horizon_yaw_reversals, self.dt_s, self.plan_speed_m_s,
                              self.alpha_max_deg, fidelity, terms)

    def for_model(self, params: VesselParams, fidelity: str = "paper",
                  terms: CoupledTerms | None = None) -> MPCSettings:
        """These settings as a controller of that model runs them: ``horizon`` the model's
        (:meth:`stages`) and ``rti_feedback`` resolved (:meth:`feedback`)."""
        changes: dict[str, Any] = {}
        n = self.stages(params, fidelity, terms)
        if n != self.horizon:
            changes["horizon"] = n
        feedback = self.feedback()
        if feedback != self.rti_feedback:
            changes["rti_feedback"] = feedback
        return dataclasses.replace(self, **changes) if changes else self

    def feedback(self) -> str:
        """The feedback phase the real-time iteration makes: ``rti_feedback``, where ``auto`` is
        ``sensitivity`` when its QP solver is HPIPM through the direct driver (a C compiler;
        :func:`kbctrl.mpc.qp.hpipm_direct`) with one SQP iteration a sample, else ``qp``."""
        if self.rti_feedback != "auto":
            return self.rti_feedback
        return "sensitivity" if self.qp_solver == "hpipm" and self.sqp_iterations == 1 and hpipm_direct() else "qp"

    def plan_margin(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None) -> float:
        """The factor on the model's minimum radii in the plan: ``plan_turn_margin``, or more where
        ``plan_turn_in`` asks for a forward radius of that many of the vessel's turn-in distances
        (:func:`kbctrl.sim.steady.turn_in_distance_m`), on a directionally stable vessel
        (:func:`turn_in_ratio`)."""
        if self.plan_turn_in <= 0.0:
            return self.plan_turn_margin
        ratio = turn_in_ratio(params, self.alpha_max_deg, fidelity, terms)
        return self.plan_turn_margin if ratio is None else max(self.plan_turn_margin, self.plan_turn_in * ratio)

    def tracking(self, params: VesselParams, fidelity: str = "paper", terms: CoupledTerms | None = None):
        """The planned-path guidance's settings (:class:`kbctrl.mpc.tracking.TrackingSettings`) for this
        model, ``plan_reverse`` resolved by :meth:`plans_reverse`."""
        from kbctrl.mpc.tracking import TrackingSettings
        reverse = self.plans_reverse(params, fidelity, terms)
        return TrackingSettings(lookahead_m=self.plan_lookahead_m, sample_m=self.plan_sample_m,
                                cusp_tolerance_m=self.plan_cusp_tolerance_m, cusp_brake_m=self.plan_cusp_brake_m,
                                replan_distance_m=self.plan_replan_distance_m, headings=self.plan_headings,
                                reverse=reverse, cross_track_scale=self.plan_cross_track_scale,
                                pass_straight_m=self.plan_pass_straight_m, pass_within=self.plan_pass_within,
                                cusp_s=self.plan_cusp_s,
                                current_replan_s=self.plan_current_replan_s,
                                lag_fraction=self.plan_lag_fraction, lag_s=self.plan_lag_s,
                                cusp_replan_deg=self.plan_cusp_replan_deg, cusp_hold=self.plan_cusp_hold,
                                start_motion=self.plan_start_motion,
                                waypoint_focus=self.plan_waypoint_focus,
                                waypoint_lookahead_m=self.plan_waypoint_lookahead_m,
                                approach_speed_m_s=self.plan_approach_speed_m_s,
                                abort_stages=self.plan_abort_stages,
                                current_change_m_s=0.02 if self.plan_replan_on_current else math.inf)

    @property
    def rates(self) -> np.ndarray:
        """Largest input change per sample: (Hz, m, rad)."""
        return np.array([self.rate_f_hz_s, self.rate_x_br_m_s, math.radians(self.rate_alpha_deg_s)]) * self.dt_s

    @property
    def advance_iterations(self) -> int:
        """The advanced-step preparation's iterations (``preparation_iterations``): ``auto`` is one
        with the planned guidance, whose references move smoothly along the plan, and two with the
        waypoint LOS guidance, whose references jump at each waypoint."""
        if self.preparation_iterations == "auto":
            return 2 if self.guidance == "los" else 1
        return int(self.preparation_iterations)

    def replace(self, **changes) -> MPCSettings:
        import dataclasses
        return dataclasses.replace(self, **changes)


_INT_FIELDS = {"horizon", "rk4_substeps", "osqp_max_iter", "ipopt_max_iter", "sqp_iterations", "plan_headings"}
_BOOL_FIELDS = {"osqp_polish", "plan_cusp_hold", "plan_start_motion", "plan_in_current", "plan_replan_on_current",
                "waypoint_final_gate", "hpipm_hot_start", "feedback_reprepare"}
GUIDANCES = ("plan", "los")
_NONNEG_INT_FIELDS = {"cost_gap_every", "preparation_budget_iterations", "plan_abort_stages", "sqp_step_stages"}
FEEDBACKS = ("auto", "qp", "sensitivity")
_CHOICES = {"solver": SOLVERS, "waypoint_rule": RULES, "guidance": GUIDANCES, "qp_solver": QP_SOLVERS,
            "rti_feedback": FEEDBACKS, "hpipm_mode": HPIPM_MODES}
_SIGNED_FIELDS = {"f_min_hz", "current_prior_north_m_s", "current_prior_east_m_s"}
_NONNEG_FIELDS = ({f.name for f in fields(MPCSettings) if f.name.startswith("w_")}
                  | {"x_br_nominal_m", "rti_step_damping", "plan_cusp_brake_m", "waypoint_margin_sigma",
                    "plan_waypoint_lookahead_m", "plan_pass_straight_m", "plan_cusp_s", "plan_approach_speed_m_s",
                    "plan_lag_fraction", "budget_ms", "plan_cusp_replan_deg", "plan_turn_in", "current_prior_sigma_m_s",
                    "f_step_hz", "qp_backoff", "horizon_yaw_reversals"})


def load_mpc_settings(path: str | Path | None = None, params: VesselParams | None = None,
                      overrides: dict | None = None) -> MPCSettings:
    """Read and check an MPC config.

    Parameters
    ----------
    path : path, optional
        The settings file; default the shipped mpc.yaml.
    params : VesselParams, optional
        With a vessel, the settings are also checked against it (rates, x_br, f limits).
    overrides : dict, optional
        Settings that replace the file's (e.g. a campaign's ``mpc_settings``), checked alike.

    Returns
    -------
    MPCSettings

    Raises
    ------
    ConfigError
        Naming the file, the key and what was expected.
    """
    path = Path(path) if path is not None else DEFAULT_MPC_CONFIG
    data = read_yaml(path)
    where = str(path)
    if overrides:
        if not isinstance(overrides, dict):
            raise ConfigError(f"{where}: overrides must be a mapping, got {overrides!r}")
        data = {**data, **overrides}
        where = f"{where} (with {', '.join(map(str, overrides))} overridden)"
    names = [f.name for f in fields(MPCSettings)]
    check_keys(data, where, required=(), optional=names)
    values = {}
    for name, raw in data.items():
        at = f"{where}: '{name}'"
        if name in _CHOICES:
            if raw not in _CHOICES[name]:
                raise ConfigError(f"{at}: expected one of {', '.join(_CHOICES[name])}, got {raw!r}")
            values[name] = raw
        elif name in _BOOL_FIELDS:
            if not isinstance(raw, bool):
                raise ConfigError(f"{at}: expected true or false, got {raw!r}")
            values[name] = raw
        elif name == "x_br_reverse_m":
            if isinstance(raw, str) and raw != "auto":
                raise ConfigError(f"{at}: expected a breaking point in m or auto, got {raw!r}")
            values[name] = raw if raw == "auto" else number(raw, at, nonneg=True)
        elif name == "preparation_iterations":
            if isinstance(raw, str) and raw != "auto":
                raise ConfigError(f"{at}: expected a number of iterations or auto, got {raw!r}")
            values[name] = raw if raw == "auto" else int(number(raw, at, integer=True, nonneg=True))
        elif name == "plan_reverse":
            if not (isinstance(raw, bool) or raw == "auto"):
                raise ConfigError(f"{at}: expected true or false or auto, got {raw!r}")
            values[name] = raw
        elif name in _NONNEG_INT_FIELDS:
            values[name] = int(number(raw, at, integer=True, nonneg=True))
        elif name in _INT_FIELDS:
            values[name] = int(number(raw, at, integer=True, positive=True))
        elif name in _SIGNED_FIELDS:
            values[name] = number(raw, at)
        elif name in _NONNEG_FIELDS:
            values[name] = number(raw, at, nonneg=True)
        elif name == "plan_pass_within":
            values[name] = number(raw, at, nonneg=True)
            if values[name] >= 1.0:
                raise ConfigError(f"{at}: a fraction of the counted circle's radius, below 1, got {raw!r}")
        elif name == "alpha_max_deg":
            values[name] = number(raw, at, lo=0.0, hi=90.0, open_interval=True)
        else:
            values[name] = number(raw, at, positive=True)
    s = MPCSettings(**values)
    if s.f_min_hz >= s.f_max_hz:
        raise ConfigError(f"{where}: 'f_min_hz' ({s.f_min_hz:g}) must be below 'f_max_hz' ({s.f_max_hz:g})")
    if s.horizon * s.dt_s < 1.0:
        raise ConfigError(f"{where}: horizon x dt_s = {s.horizon * s.dt_s:g} s is too short to steer (need >= 1 s)")
    if abs(round(s.dt_s / 0.01) * 0.01 - s.dt_s) > 1e-9:
        raise ConfigError(f"{where}: 'dt_s' ({s.dt_s:g}) must be a multiple of the plant step 0.01 s")
    if s.hpipm_hot_start and s.hpipm_mode == "speed_abs" and s.rti_feedback != "sensitivity":
        raise ConfigError(f"{where}: 'hpipm_hot_start: true' needs an hpipm_mode that checks its residuals "
                          f"(speed, balance, robust), not speed_abs, which stops on complementarity alone; "
                          f"set hpipm_hot_start: false to keep speed_abs")
    if s.rti_feedback == "sensitivity" and (s.qp_solver != "hpipm" or s.sqp_iterations != 1):
        raise ConfigError(f"{where}: 'rti_feedback: sensitivity' needs qp_solver hpipm and sqp_iterations 1 "
                          f"(got {s.qp_solver}, {s.sqp_iterations})")
    if s.f_step_hz > s.rates[0] + 1e-12:
        raise ConfigError(f"{where}: 'f_step_hz' ({s.f_step_hz:g}) exceeds one sample's rate limit "
                          f"rate_f_hz_s x dt_s = {s.rates[0]:g} Hz: f could never leave a step")
    if params is not None:
        if path.resolve() == Path(DEFAULT_MPC_CONFIG).resolve():
            s = _fit_to_vessel(s, params, where, set(overrides or ()))
        check_against_vessel(s, params, where)
    return s


def _fit_to_vessel(s: MPCSettings, params: VesselParams, where: str, given: set) -> MPCSettings:
    """The shipped settings fitted to a vessel that cannot do what they ask, with a warning each:
    they are the Knifebot's, not a mistake of the user's. Wave limits above its ``f_max`` are cut
    to it, and a plan speed beyond its straight speed at ``f_max_hz`` to :data:`PLAN_SPEED_CAP` of
    that (the shipped plan's share, 2.4 of 3 Hz), the approach speed no faster than the plan.
    What the user set (``given``) is left for :func:`check_against_vessel` and
    :meth:`MPCSettings.plan_limits` to refuse."""
    fm = params.f_max_hz
    if s.f_max_hz > fm and "f_max_hz" not in given:
        warnings.warn(f"{where}: 'f_max_hz' ({s.f_max_hz:g} Hz) is above the vessel's f_max ({fm:g} Hz): "
                      f"using {fm:g} Hz", stacklevel=3)
        s = s.replace(f_max_hz=fm)
    if -s.f_min_hz > fm and "f_min_hz" not in given:
        warnings.warn(f"{where}: 'f_min_hz' ({s.f_min_hz:g} Hz) is beyond the vessel's f_max ({fm:g} Hz) "
                      f"reversed: using {-fm:g} Hz", stacklevel=3)
        s = s.replace(f_min_hz=-fm)
    top = s.f_max_hz * speed_per_hz(params)
    if s.plan_speed_m_s > top and "plan_speed_m_s" not in given:
        speed = PLAN_SPEED_CAP * top
        warnings.warn(f"{where}: 'plan_speed_m_s' ({s.plan_speed_m_s:g} m/s) exceeds the vessel's straight speed "
                      f"at f_max_hz = {s.f_max_hz:g} Hz ({top:.3f} m/s): planning at {speed:.3f} m/s, "
                      f"{PLAN_SPEED_CAP:g} of it", stacklevel=3)
        s = s.replace(plan_speed_m_s=speed)
        if s.plan_approach_speed_m_s > speed and "plan_approach_speed_m_s" not in given:
            s = s.replace(plan_approach_speed_m_s=speed)
    return s


def check_against_vessel(s: MPCSettings, params: VesselParams, where: str = "MPC settings") -> None:
    if s.f_max_hz > params.f_max_hz or -s.f_min_hz > params.f_max_hz:
        raise UserError(f"{where}: f limits [{s.f_min_hz:g}, {s.f_max_hz:g}] Hz exceed the vessel's "
                        f"f_max = {params.f_max_hz:g} Hz")
    if s.x_br_nominal_m > params.l_fin_m:
        raise UserError(f"{where}: 'x_br_nominal_m' ({s.x_br_nominal_m:g}) exceeds L_fin = {params.l_fin_m:g} m")
    if s.x_br_reverse_m != "auto" and float(s.x_br_reverse_m) > params.l_fin_m:
        raise UserError(f"{where}: 'x_br_reverse_m' ({float(s.x_br_reverse_m):g}) exceeds L_fin = {params.l_fin_m:g} m")


# --------------------------------------------------------------------------- problem

def coupling_terms(x_br, alpha, c_limit: float):
    """The softened actuator coupling's two terms, ``(+-x_br sin(alpha) - C cos(alpha)) / C`` (<= 0 when it holds).

    Plain arithmetic through casadi's sin and cos, so the OCP's symbols and a plan's numbers
    (the rollout's slacks) use this one expression.
    """
    s, c = ca.sin(alpha), ca.cos(alpha)
    return (x_br * s - c_limit * c) / c_limit, (-x_br * s - c_limit * c) / c_limit


class OCP:
    """The optimal control problem's symbols and Functions, built once per (settings, model)."""

    def __init__(self, settings: MPCSettings, params: VesselParams, fidelity: str = "paper",
                 terms: CoupledTerms | None = None):
        self.settings = s = settings.for_model(params, fidelity, terms)
        self.N = N = s.horizon
        model = model_for(params, fidelity, terms)
        self.step = step = rk4_step(model, s.dt_s, s.rk4_substeps)
        c_limit = params.coupling_limit_m
        # ---- variables, stage by stage: z_0, a_0, sl_0, z_1, ..., z_N
        Z = [ca.SX.sym(f"z{k}", NZ) for k in range(N + 1)]
        A = [ca.SX.sym(f"a{k}", NU) for k in range(N)]
        SL = [ca.SX.sym(f"sl{k}", NS) for k in range(N)]
        parts, self.iz, self.ia, self.isl = [], [], [], []
        offset = 0
        for k in range(N + 1):
            parts.append(Z[k])
            self.iz.append(np.arange(offset, offset + NZ))
            offset += NZ
            if k < N:
                parts.append(A[k])
                self.ia.append(np.arange(offset, offset + NU))
                offset += NU
                parts.append(SL[k])
                self.isl.append(np.arange(offset, offset + NS))
                offset += NS
        w = ca.vertcat(*parts)
        self.nw = offset
        self.ia_all = np.concatenate(self.ia)
        self.rates_all = np.tile(s.rates, N)
        """Each planned input's rate limit (one sample's), in ``ia_all``'s order."""
        k_step = min(N, s.sqp_step_stages) if s.sqp_step_stages > 0 else N
        self.ia_step, self.rates_step = self.ia_all[:NU * k_step], self.rates_all[:NU * k_step]
        """The planned inputs :func:`input_step` measures (the first ``sqp_step_stages`` stages'; 0: all)
        and their rate limits."""
        # ---- parameters: measured z, stage parameters, vessel parameters, the current's estimate
        z_init = ca.SX.sym("z_init", NZ)
        SP = ca.SX.sym("stage", G.N_STAGE_PARAMS, N + 1)
        p = ca.SX.sym("p", NP)
        current = ca.SX.sym("c", NC)
        P = ca.vertcat(z_init, ca.vec(SP), p, current)
        self.np_ = P.numel()
        # ---- constraints: initial value, then each stage's dynamics, rates and coupling
        self.stage_constraints = self._stage_constraints_function(step, c_limit)
        rates = s.rates
        gs = [Z[0] - z_init] + [self.stage_constraints(Z[k], A[k], SL[k], Z[k + 1], p, current) for k in range(N)]
        lbg = [np.zeros(NZ)] + [np.concatenate([np.zeros(NZ), -rates, np.full(NS, -np.inf)])] * N
        ubg = [np.zeros(NZ)] + [np.concatenate([np.zeros(NZ), rates, np.zeros(NS)])] * N
        g = ca.vertcat(*gs)
        self.lbg, self.ubg = np.concatenate(lbg), np.concatenate(ubg)
        # ---- bounds on the inputs and slacks (states are free)
        self.lbx = np.full(self.nw, -np.inf)
        self.ubx = np.full(self.nw, np.inf)
        a_max = math.radians(s.alpha_max_deg)
        for ia, isl in zip(self.ia, self.isl):
            self.lbx[ia] = [s.f_min_hz, 0.0, -a_max]
            self.ubx[ia] = [s.f_max_hz, params.l_fin_m, a_max]
            self.lbx[isl] = 0.0
        # ---- cost: least-squares residuals per stage, L1 on the slacks
        # The centre of f's regulariser: the wave that swims steadily at u_ref (u is linear in f).
        f_cruise = s.u_ref_m_s / speed_per_hz(params, fidelity, terms)
        self.x_br_astern_m = s.x_br_astern(params, fidelity, terms)
        self.stage_residual = self._stage_residual_function(s, f_cruise, self.x_br_astern_m)
        res = [self.stage_residual(Z[k], A[k] if k < N else Z[k][NX:], SP[:, k], current) for k in range(N + 1)]
        R = ca.vertcat(*res)
        slack = ca.vertcat(*SL)
        J = 0.5 * ca.sumsqr(R) + s.w_slack * ca.sum1(slack)
        self.nlp = {"x": w, "p": P, "f": J, "g": g}
        # ---- the QP of one Gauss-Newton SQP iteration, in OSQP's layout
        sel = np.flatnonzero(np.isfinite(self.lbx) | np.isfinite(self.ubx))
        self.bound_idx = sel
        qp = self._qp_function()
        self.qp_data = Native(qp)
        self.cost = ca.Function("kb_mpc_cost", [w, P], [J])
        self.p_vessel = param_vector(params)
        self.params = params

    @staticmethod
    def _stage_constraints_function(step: ca.Function, c_limit: float) -> ca.Function:
        """One stage's constraint rows ``(z_k, a_k, sl_k, z_{k+1}, p, c)``: the dynamics
        ``z_{k+1} - (RK4(s_k, a_k), a_k) = 0``, the rates ``a_k - a_{k-1}`` (within +-rates) and the
        softened coupling's two terms minus their slacks (<= 0); the NLP and the QP both use it."""
        z, z1 = ca.SX.sym("z", NZ), ca.SX.sym("z1", NZ)
        a, sl = ca.SX.sym("a", NU), ca.SX.sym("sl", NS)
        p, c = ca.SX.sym("p", NP), ca.SX.sym("c", NC)
        # Divided by C, so the slack and its multiplier are O(1) like the rest of the problem.
        starboard, port = coupling_terms(a[1], a[2], c_limit)
        g = ca.vertcat(z1 - ca.vertcat(step(z[:NX], a, p, c), a), a - z[NX:], starboard - sl[0], port - sl[1])
        return ca.Function("kb_mpc_stage_constraints", [z, a, sl, z1, p, c], [g])

    def _qp_function(self) -> ca.Function:
        """The Gauss-Newton QP's data at ``(w, P)``: ``Hx`` and ``Ax`` (the nonzeros of :attr:`H_sp`,
        upper triangle, and :attr:`A_sp`), ``q`` and ``g``; sets those patterns.

        Built stage by stage: one stage's constraints, their Jacobian, its residual's ``J^T J``
        and ``J^T r`` are one Function, mapped over the horizon, and its outputs are gathered
        into the whole QP's nonzeros. No two stages share a variable in the residuals, nor a
        row in the constraints, so each nonzero comes from one stage (the Hessian's diagonal
        adds the regularisation). The compiled code then holds one stage, not N of them: the
        same numbers as differentiating the whole NLP (tested), from a library 1/8 (paper) to
        1/22 (coupled) the size of the whole NLP's unrolled one (95 kB and 214 kB), which stays
        in the processor's caches between the samples: the coupled QP's data in closed loop
        took 0.47-0.68 ms that way, 0.17 ms this way."""
        s, N, n = self.settings, self.N, self.nw
        n_sp = G.N_STAGE_PARAMS
        z, z1 = ca.SX.sym("z", NZ), ca.SX.sym("z1", NZ)
        a, sl = ca.SX.sym("a", NU), ca.SX.sym("sl", NS)
        sp_, p, c = ca.SX.sym("sp", n_sp), ca.SX.sym("p", NP), ca.SX.sym("c", NC)
        g = self.stage_constraints(z, a, sl, z1, p, c)
        Jg = ca.jacobian(g, ca.vertcat(z, a, sl, z1))
        r = self.stage_residual(z, a, sp_, c)
        Jr = ca.jacobian(r, ca.vertcat(z, a))
        Hk = ca.triu(ca.mtimes(Jr.T, Jr))
        r_N = self.stage_residual(z, z[NX:], sp_, c)
        Jr_N = ca.jacobian(r_N, z)
        H_N = ca.triu(ca.mtimes(Jr_N.T, Jr_N))
        nz = ca.vertcat
        stage = ca.Function("kb_mpc_qp_stage", [z, a, sl, z1, sp_, p, c],
                            [ca.densify(g), nz(*Jg.nonzeros()), nz(*Hk.nonzeros()),  # type: ignore[call-overload]
                             ca.densify(ca.mtimes(Jr.T, r))])
        terminal = ca.Function("kb_mpc_qp_terminal", [z, sp_, c],
                               [nz(*H_N.nonzeros()), ca.densify(ca.mtimes(Jr_N.T, r_N))])  # type: ignore[call-overload]
        # ---- the patterns: where each stage's nonzeros go (rows and columns of the whole QP)
        per = NZ + NU + NS
        h_rows: list[np.ndarray] = []
        h_cols: list[np.ndarray] = []
        a_rows: list[np.ndarray] = []
        a_cols: list[np.ndarray] = []

        def place(sp_local: ca.Sparsity, rows: np.ndarray, cols: np.ndarray, out_r: list, out_c: list) -> None:
            colind, row = sp_local.get_ccs()
            col = np.repeat(np.arange(sp_local.size2()), np.diff(colind))
            out_r.append(rows[np.asarray(row, dtype=int)])
            out_c.append(cols[col])

        for k in range(N):
            v = np.r_[self.iz[k], self.ia[k]]
            place(Hk.sparsity(), v, v, h_rows, h_cols)
        place(H_N.sparsity(), self.iz[N], self.iz[N], h_rows, h_cols)
        n_stage_h = int(sum(len(x) for x in h_rows))
        h_rows.append(np.arange(n))          # the regularisation's diagonal
        h_cols.append(np.arange(n))
        a_rows.append(np.arange(NZ))         # the initial value: z_0 - z_init
        a_cols.append(self.iz[0])
        for k in range(N):
            cols = np.r_[self.iz[k], self.ia[k], self.isl[k], self.iz[k + 1]]
            place(Jg.sparsity(), NZ + k * per + np.arange(per), cols, a_rows, a_cols)
        n_g = NZ + N * per
        a_rows.append(n_g + np.arange(len(self.bound_idx)))   # the bounds' rows: w[sel]
        a_cols.append(self.bound_idx)
        self.H_sp, H_src = _pattern(n, n, h_rows, h_cols, n_stage_h)
        self.A_sp, A_src = _pattern(n_g + len(self.bound_idx), n, a_rows, a_cols, N * Jg.nnz(), first=NZ)
        # ---- the whole QP from the mapped stages
        W, P = ca.MX.sym("w", n), ca.MX.sym("P", self.np_)
        blocks = ca.reshape(W[:N * per], per, N)
        Zk, Ak, SLk = blocks[:NZ, :], blocks[NZ:NZ + NU, :], blocks[NZ + NU:, :]
        z_N = W[N * per:]
        SP = ca.reshape(P[NZ:NZ + n_sp * (N + 1)], n_sp, N + 1)
        pv, cur = P[NZ + n_sp * (N + 1):NZ + n_sp * (N + 1) + NP], P[-NC:]
        g_k, Jg_k, H_k, q_k = stage.map(N)(Zk, Ak, SLk, ca.horzcat(Zk[:, 1:], z_N), SP[:, :N], pv, cur)
        Hx_N, q_N = terminal(z_N, SP[:, N], cur)
        # Every nonzero from its stage (index -1: none; the appended zero), then the constants.
        H_vals = ca.vertcat(ca.vec(H_k), Hx_N, 0)
        H_c = np.zeros(self.H_sp.nnz())
        diag = _nz_index(self.H_sp, np.arange(n), np.arange(n))
        H_c[diag] = self._regularisation()
        Hx = H_vals[np.where(H_src < 0, H_vals.numel() - 1, H_src).tolist()] + H_c
        A_vals = ca.vertcat(ca.vec(Jg_k), 0)
        Ax = A_vals[np.where(A_src < 0, A_vals.numel() - 1, A_src).tolist()] + ca.DM((A_src == -2).astype(float))
        q = ca.vertcat(ca.vec(ca.vertcat(q_k, s.w_slack * ca.DM.ones(NS, N))), q_N)
        g_all = ca.vertcat(W[:NZ] - P[:NZ], ca.vec(g_k))
        return ca.Function("kb_mpc_qp", [W, P], [Hx, q, Ax, g_all], ["w", "P"], ["Hx", "q", "Ax", "g"])

    def _regularisation(self) -> np.ndarray:
        """The diagonal added to the QP's Gauss-Newton Hessian, on the step from the linearisation point.

        A tiny diagonal keeps the QP strictly convex in the slacks and free states.
        On the inputs, ``rti_step_damping / rate^2`` (Levenberg-Marquardt): a step of
        one sample's rate limit in one input of one stage costs ``rti_step_damping / 2``.
        It damps the step only, so a converged SQP (step 0) solves the same NLP.
        """
        reg = np.full(self.nw, 1e-8)
        for ia in self.ia:
            reg[ia] += self.settings.rti_step_damping / self.settings.rates ** 2
        return reg

    @staticmethod
    def _stage_residual_function(s: MPCSettings, f_cruise: float, x_br_astern: float) -> ca.Function:
        z = ca.SX.sym("z", NZ)
        a = ca.SX.sym("a", NU)
        sp_ = ca.SX.sym("sp", G.N_STAGE_PARAMS)
        c = ca.SX.sym("c", NC)
        x, y, psi, u = z[0], z[1], z[2], z[3]
        a_prev = z[NX:]
        los_n, los_e, e = G.los_direction(sp_[G.P0X], sp_[G.P0Y], sp_[G.TX], sp_[G.TY], x, y, sp_[G.LOOK])
        los = ca.vertcat(los_n, los_e)
        los = los / ca.sqrt(ca.sumsqr(los))
        to_wp = ca.vertcat(sp_[G.WX] - x, sp_[G.WY] - y)
        # Pursuit direction, its length tapered inside 0.1 m so it is smooth at the waypoint itself.
        pursuit = to_wp / ca.sqrt(ca.sumsqr(to_wp) + 0.01)
        course = sp_[G.M_LOS] * los + sp_[G.M_PUR] * pursuit + sp_[G.M_FIX] * ca.vertcat(sp_[G.HX], sp_[G.HY])
        # The guidance gives a course over ground; in a current c the vessel must head along
        # u_ref * course - c (the crab angle) for its track over ground to follow it. With no
        # current h_ref is the course itself. (Assumes a current slower than u_ref.)
        # Reversing (DIR = -1), the vessel points against its course: its stern leads.
        water = s.u_ref_m_s * ca.fabs(sp_[G.U_SCALE]) * course - c
        h_ref = sp_[G.DIR] * ca.norm_2(course) * water / ca.norm_2(water)
        h = ca.vertcat(ca.cos(psi), ca.sin(psi))
        astern = 0.5 * (1.0 - sp_[G.DIR])   # 1 on a backing stage, 0 forwards
        x_br_ref = s.x_br_nominal_m + (x_br_astern - s.x_br_nominal_m) * astern
        r = ca.vertcat(
            math.sqrt(s.w_cross_track) * sp_[G.W_CTE] * e,
            math.sqrt(s.w_heading) * (h - h_ref),
            # Speed through the water, which is what gives the fin its authority.
            math.sqrt(s.w_speed) * (u - (c[0] * ca.cos(psi) + c[1] * ca.sin(psi)) - sp_[G.U_SCALE] * s.u_ref_m_s),
            # f towards the steady wave of the stage's speed reference (u is linear in f): the cruise
            # value forwards, its reversed counterpart when backing, so backing is not pulled forwards.
            math.sqrt(s.w_f) * (a[0] - f_cruise * sp_[G.U_SCALE]),
            # x_br towards its nominal forwards and towards x_br_astern on the plan's backing stages
            # (DIR = -1), where the fin may steer only at other rays (the coupled fidelity).
            math.sqrt(s.x_br_weight(x_br_astern)) * (a[1] - x_br_ref),
            math.sqrt(s.w_alpha) * a[2],
            math.sqrt(s.w_rate_f) * (a[0] - a_prev[0]) / s.dt_s,
            math.sqrt(s.w_rate_x_br) * (a[1] - a_prev[1]) / s.dt_s,
            math.sqrt(s.w_rate_alpha) * (a[2] - a_prev[2]) / s.dt_s,
        )
        return ca.Function("kb_mpc_stage_residual", [z, a, sp_, c], [r])

    def parameters(self, z_init: np.ndarray, stage: np.ndarray, p_vessel: np.ndarray | None = None,
                   current: np.ndarray | None = None) -> np.ndarray:
        """The parameter vector P; ``stage`` is (N + 1, N_STAGE_PARAMS), one row per stage.

        ``current``: (north, east) m/s.
        """
        pv = self.p_vessel if p_vessel is None else p_vessel
        c = np.zeros(NC) if current is None else np.asarray(current, dtype=float)
        return np.concatenate([z_init, stage.ravel(order="C"), pv, c])

    def stage_cost(self, z: np.ndarray, a: np.ndarray, stage: np.ndarray, current=(0.0, 0.0)) -> float:
        """0.5 |residual|^2 of one stage: the closed-loop cost adds these up."""
        return 0.5 * float(ca.sumsqr(self.stage_residual(z, a, stage, current)))


@functools.lru_cache(maxsize=8)
def build_ocp(settings: MPCSettings, params: VesselParams, fidelity: str = "paper",
              terms: CoupledTerms | None = None) -> OCP:
    return OCP(settings, params, fidelity, terms)


# --------------------------------------------------------------------------- solvers

def input_step(ocp: OCP, w: np.ndarray, w_bar: np.ndarray) -> float:
    """The largest change of a planned input from ``w_bar`` to ``w``, in one sample's rate limits, over
    the first ``sqp_step_stages`` stages (0: the whole horizon)."""
    ia = ocp.ia_step
    d = w[ia]
    d -= w_bar[ia]
    np.abs(d, out=d)
    d /= ocp.rates_step
    return float(d.max())


@dataclass
class SolveInfo:
    ok: bool
    """A solution was returned (solved, or solved inaccurately)."""
    status: str
    iterations: int
    inaccurate: bool = False
    """Returned, but not to the requested tolerance (OSQP's "solved inaccurate", IPOPT's acceptable level)."""


class RTISolver:
    """Gauss-Newton SQP iterations, their QP set up once and updated in place, split as acados splits them.

    * :meth:`prepare` (after the input is sent): linearise at the shifted plan,
      evaluate the QP's matrices, gradient and bounds, and hand them to the QP
      solver (HPIPM takes its stage blocks, OSQP factors its KKT matrix, DAQP
      condenses the states out); :meth:`advance` iterates there further on the
      predicted initial state (the advanced-step preparation);
    * :meth:`feedback` (when the measurement arrives): embed the measured initial
      state in the bounds of the initial-value rows, which is all of the QP that
      depends on it, and solve.

    ``solve`` is both at once. The QP solver is the settings' ``qp_solver``
    (:mod:`kbctrl.mpc.qp`; OSQP takes ``osqp_eps``, ``osqp_max_iter`` and ``osqp_polish``).
    """

    name = "rti"

    def __init__(self, ocp: OCP):
        self.ocp = ocp
        s = ocp.settings
        n = ocp.nw
        self.lb_all = np.concatenate([ocp.lbg, ocp.lbx[ocp.bound_idx]])
        self.ub_all = np.concatenate([ocp.ubg, ocp.ubx[ocp.bound_idx]])
        self.n_g = len(ocp.lbg)
        if s.qp_solver == "osqp":
            self._backend = make_qp("osqp", eps=s.osqp_eps, max_iter=s.osqp_max_iter, polish=s.osqp_polish)
        elif s.qp_solver == "hpipm":
            # The sensitivities need the relative form's last factorisation: speed_abs gives way to speed there.
            mode = "speed" if s.rti_feedback == "sensitivity" and s.hpipm_mode == "speed_abs" else s.hpipm_mode
            self._backend = make_qp("hpipm", eps=s.hpipm_eps, mode=mode, hot_start=s.hpipm_hot_start)
        else:
            self._backend = make_qp(s.qp_solver)
        self.backoff = 0.0 if self._backend.exact else s.qp_backoff
        if self.backoff > 0:
            # A first-order solver's tolerance is absolute as well as relative: no input is drawn in
            # by less than 2 eps (OSQP's; proxqp's default is tighter).
            self._back_off(np.maximum(self.backoff * s.rates, 2.0 * s.osqp_eps))
        self.qp_name = s.qp_solver
        self.solver: QPBackend | None = None
        self._structure = OCPStructure.from_ocp(ocp)
        self._H = _csc(ocp.H_sp, n, n)
        self._A = _csc(ocp.A_sp, len(self.lb_all), n)
        self._iz0 = ocp.iz[0]
        self._qp_data = ocp.qp_data.bound()
        self._lin = np.zeros(len(self.lb_all))
        self._prepared: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.sensitivity = s.rti_feedback == "sensitivity"
        if self.sensitivity:
            if not hasattr(self._backend, "enable_sensitivities"):
                raise UserError("rti_feedback: sensitivity needs HPIPM's direct driver (a C compiler), "
                                "not its casadi.conic fallback")
            self._backend.enable_sensitivities()
        # The tangential predictor (predict): the linearisation point of the QP solved at the predicted state.
        self._predictor: np.ndarray | None = None

    @property
    def qp_hot_start(self) -> dict | None:
        """The QP solver's hot starts so far: ``hot_solves`` (solves started hot) and ``cold_fallbacks``
        (hot solves that failed and were redone cold); None where it does not hot-start."""
        be = self._backend
        if not isinstance(be, HPIPMBackend) or not be.hot_start:
            return None
        return {"hot_solves": be.hot_solves, "cold_fallbacks": be.hot_fallbacks}

    @property
    def qp_blasfeo(self) -> str | None:
        """The BLASFEO HPIPM runs on (:func:`kbctrl.mpc.qp.hpipm_blasfeo`); None for another QP solver."""
        return hpipm_blasfeo() if isinstance(self._backend, HPIPMBackend) else None

    def _back_off(self, delta: np.ndarray) -> None:
        """Tighten the QP's input bounds and rate limits by ``delta`` (per input) for an inexact QP solver.

        OSQP stops at a tolerance, so its solution can sit that far outside a bound;
        solving a QP whose bounds are drawn in by more than that keeps its own input
        inside the true ones. The NLP (IPOPT) and the projection keep the true bounds.
        """
        ocp = self.ocp
        per = NZ + NU + NS
        for k in range(ocp.N):
            rows = NZ + k * per + NZ + np.arange(NU)
            self.lb_all[rows] += delta
            self.ub_all[rows] -= delta
        pos = {int(j): r for r, j in enumerate(ocp.bound_idx)}
        for ia in ocp.ia:
            rows = self.n_g + np.array([pos[int(j)] for j in ia])
            self.lb_all[rows] += delta
            self.ub_all[rows] -= delta

    def shift(self) -> None:
        """The plan was shifted one sample on: HPIPM's hot start shifts its multipliers with it."""
        if isinstance(self._backend, HPIPMBackend) and self._backend.hot_start:
            self._backend.shift_duals()

    # ---- the two phases
    def prepare(self, w_bar: np.ndarray, P: np.ndarray) -> None:
        """Linearise at ``w_bar`` with the parameters ``P`` (its initial state a placeholder) and load the QP."""
        # The QP's data in buffers kept from call to call (the backend copies what it keeps).
        Hx, q, Ax, g = (a.ravel() for a in self._qp_data(w_bar, P))
        lin = self._lin
        lin[:self.n_g] = g
        np.take(w_bar, self.ocp.bound_idx, out=lin[self.n_g:])
        lo, hi = self.lb_all - lin, self.ub_all - lin
        self._load(Hx, q, Ax, lo, hi)
        self._prepared = (w_bar, lo, hi)

    def predict(self, P: np.ndarray) -> None:
        """With ``rti_feedback: sensitivity``, the end of the preparation: solve the prepared QP at the
        predicted initial state ``P[:NZ]`` and keep the interior point's KKT factorisation at its exit,
        so that the feedback is one solve of that KKT system with the measured state's change (the
        tangential predictor: the QP's solution while its active set holds). Without it, nothing."""
        self._predictor = None
        if not self.sensitivity or self._prepared is None or self.solver is None:
            return
        w_bar = self._prepared[0]
        _, info = self._embed_and_solve(P[:NZ], keep=True)
        if info.ok and not info.inaccurate:
            self._predictor = w_bar

    def _predicted(self, z_init: np.ndarray) -> np.ndarray | None:
        """The tangential predictor's plan for the measured ``z_init``, or None where it does not hold:
        no predictor, or an active set that changes either way (a side of one of the QP's inequality
        rows taken past its bound by more than 1e-6, or an active side released: a multiplier above
        the interior point's level of an inactive row, 1e-6, predicted to change sign).

        The interior point's sensitivities are its barrier problem's: a row active at the
        prediction moves off its bound by ~1e-5 of the state's change, so rows may be passed by
        ``1e-6`` (the projection enforces them exactly)."""
        w_bar = self._predictor
        if w_bar is None or self._prepared is None or self.solver is None:
            return None
        # HPIPMBackend's (checked at init)
        x = self.solver.tangent(slice(0, NZ), z_init - w_bar[self._iz0], 1e-6)  # type: ignore[attr-defined]
        return None if x is None else w_bar + x

    def feedback(self, z_init: np.ndarray, P: np.ndarray, budget_s: float = 0.0) -> tuple[np.ndarray, SolveInfo]:
        """Embed ``z_init`` in the prepared QP and solve it; then the further SQP iterations, if any.

        With ``rti_feedback: sensitivity`` and a predictor from :meth:`predict` whose first input
        keeps to the QP's rows on it, the plan is the predictor's (status ``sensitivity``, no
        solve); else the QP is solved. With a budget (s), OSQP is told to stop there; the caller
        judges the overrun.
        """
        if self.sensitivity:
            w = self._predicted(z_init)
            self._predictor = None
            if w is not None:
                self._prepared = None
                return w, SolveInfo(True, "sensitivity", 0)
        w_bar = self._prepared[0] if self._prepared is not None else None
        w, info = self._embed_and_solve(z_init, budget_s)
        if not info.ok or self.ocp.settings.sqp_iterations == 1:
            return w, info
        assert w_bar is not None
        P = P.copy()
        P[:NZ] = z_init
        return self._further_iterations(w_bar, w, P, info)

    def solve(self, w_bar: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        """``sqp_iterations`` Gauss-Newton SQP iterations from ``w_bar`` (one: real-time iteration)."""
        self.prepare(w_bar, P)
        return self.feedback(P[:NZ], P)

    def iterate(self, w_bar: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        """One Gauss-Newton SQP iteration from ``w_bar`` (its initial state ``P``'s)."""
        self.prepare(w_bar, P)
        return self._embed_and_solve(P[:NZ])

    def advance(self, w_bar: np.ndarray, P: np.ndarray, iterations: int, budget: int | None = None) -> np.ndarray:
        """Up to ``iterations`` SQP iterations on the prepared QP with ``P``'s own initial state (the
        predicted one), each linearised anew; returns the point the QP is prepared at for the feedback.

        The advanced-step RTI's preparation: the plan converges on the problem of the predicted
        state while the vessel swims, and the feedback's one QP starts from there. Stops early
        once the inputs move by less than ``sqp_step_tol`` of a rate limit, once its QPs have
        taken ``budget`` interior-point iterations (the first QP is always made), or on a failed
        solve (the QP is then prepared at the last good point).
        """
        # Iterates on the way to the feedback's QP: HPIPM's tolerance is the looser hpipm_preparation_eps
        # there (the feedback's QP is solved to hpipm_eps from the last of them).
        hpipm = self._backend if isinstance(self._backend, HPIPMBackend) else None
        if hpipm is not None:
            hpipm.set_tolerance(self.ocp.settings.hpipm_preparation_eps)
        try:
            w, info = self._embed_and_solve(P[:NZ])
            if info.ok:
                w, info = self._further_iterations(w_bar, w, P, info, iterations - 1, budget)
        finally:
            if hpipm is not None:
                hpipm.set_tolerance(None)
        self.prepare(w, P)
        return w

    # ---- inside
    def _further_iterations(self, w_bar: np.ndarray, w: np.ndarray, P: np.ndarray, first: SolveInfo,
                            more: int | None = None, budget: int | None = None) -> tuple[np.ndarray, SolveInfo]:
        """Up to ``more`` (default ``sqp_iterations - 1``) iterations after the QP linearised at
        ``w_bar`` gave ``w``, while the plan's inputs still move by ``sqp_step_tol`` rate limits or
        more: after a reference switch, not in steady tracking; with a ``budget``, only while the
        QPs so far (``first`` included) took fewer interior-point iterations than it. On a failed
        solve, the last point linearised at and a failed SolveInfo."""
        s = self.ocp.settings
        iters, inaccurate, info = first.iterations, first.inaccurate, first
        for _ in range(s.sqp_iterations - 1 if more is None else more):
            if input_step(self.ocp, w, w_bar) < s.sqp_step_tol:
                break
            if budget is not None and iters >= budget:
                break
            self.prepare(w, P)
            w_bar = w
            w, info = self._embed_and_solve(P[:NZ])
            iters += info.iterations
            inaccurate |= info.inaccurate
            if not info.ok:
                return w_bar, SolveInfo(False, info.status, iters)
        return w, SolveInfo(True, info.status, iters, inaccurate)

    def _embed_and_solve(self, z_init: np.ndarray, budget_s: float = 0.0,
                         keep: bool = False) -> tuple[np.ndarray, SolveInfo]:
        """Solve the prepared QP with its initial state ``z_init``; ``keep``: the preparation stays for another."""
        if self._prepared is None or self.solver is None:
            raise RuntimeError("feedback before any preparation")
        w_bar = self._prepared[0]
        if not keep:
            self._prepared = None
        # The initial-value rows z_0 - z_init = 0, linearised at w_bar: the step of z_0 is fixed. The
        # solver holds the prepared bounds in every other row.
        self._set_time_limit(budget_s)
        self.solver.set_equal(slice(0, NZ), z_init - w_bar[self._iz0])
        return self._solve(w_bar)

    def _set_time_limit(self, budget_s: float) -> None:
        if self.solver is not None:
            self.solver.time_limit(budget_s)

    def _load(self, Hx, q, Ax, lo, hi) -> None:
        if self.solver is None:
            H0 = self._H.copy()
            H0.data = Hx
            A0 = self._A.copy()
            A0.data = Ax
            self._backend.setup(H0, q, A0, lo, hi, self._structure)
            self.solver = self._backend
        else:
            self.solver.update(Px=Hx, Ax=Ax, q=q, l=lo, u=hi)

    def _solve(self, w_bar: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        assert self.solver is not None
        res = self.solver.solve()
        ok = res.ok and bool(np.isfinite(res.x).all())
        if not ok:
            return w_bar, SolveInfo(False, res.status, res.iterations)
        return w_bar + res.x, SolveInfo(True, res.status, res.iterations, inaccurate=res.inaccurate)


class IpoptSolver:
    """The full NLP to convergence with IPOPT (exact Hessian): the reference.

    Its preparation only keeps the warm start; the whole solve is feedback.
    """

    name = "ipopt"

    def __init__(self, ocp: OCP):
        self.ocp = ocp
        s = ocp.settings
        opts: dict[str, Any] = {"ipopt": {"print_level": 0, "tol": s.ipopt_tol, "max_iter": s.ipopt_max_iter,
                                          "sb": "yes", "mu_strategy": "adaptive"},
                                "print_time": False, "error_on_fail": False}
        self.nlpsol = ca.nlpsol("kb_mpc_ipopt", "ipopt", ocp.nlp, opts)
        self._w_bar: np.ndarray | None = None

    def prepare(self, w_bar: np.ndarray, P: np.ndarray) -> None:
        self._w_bar = w_bar

    def advance(self, w_bar: np.ndarray, P: np.ndarray, iterations: int, budget: int | None = None) -> np.ndarray:
        """Nothing to iterate in the preparation: the feedback solves the NLP to convergence."""
        return w_bar

    def predict(self, P: np.ndarray) -> None:
        """No tangential predictor: the feedback solves the NLP."""

    def shift(self) -> None:
        """Nothing to shift: the warm start is the shifted plan itself."""

    def feedback(self, z_init: np.ndarray, P: np.ndarray, budget_s: float = 0.0) -> tuple[np.ndarray, SolveInfo]:
        assert self._w_bar is not None
        P = P.copy()
        P[:NZ] = z_init
        return self.solve(self._w_bar, P)

    def solve(self, w_bar: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, SolveInfo]:
        o = self.ocp
        sol = self.nlpsol(x0=w_bar, p=P, lbx=o.lbx, ubx=o.ubx, lbg=o.lbg, ubg=o.ubg)
        st = self.nlpsol.stats()
        ok = bool(st["success"])
        w = np.asarray(sol["x"]).ravel()
        return (w if ok else w_bar), SolveInfo(ok, st["return_status"], int(st.get("iter_count", 0)),
                                               inaccurate=st["return_status"] == "Solved_To_Acceptable_Level")


def _csc(sp_: ca.Sparsity, nrow: int, ncol: int) -> sp.csc_matrix:
    colind, row = sp_.get_ccs()
    return sp.csc_matrix((np.ones(len(row)), np.asarray(row), np.asarray(colind)), shape=(nrow, ncol))


def _nz_index(sp_: ca.Sparsity, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """The positions of entries (rows, cols) among the pattern's nonzeros (column-major)."""
    colind, row = sp_.get_ccs()
    key = np.repeat(np.arange(sp_.size2()), np.diff(colind)) * sp_.size1() + np.asarray(row)
    return np.searchsorted(key, np.asarray(cols) * sp_.size1() + np.asarray(rows))


def _pattern(nrow: int, ncol: int, rows: list, cols: list, n_src: int,
             first: int = 0) -> tuple[ca.Sparsity, np.ndarray]:
    """The pattern of entries listed block by block, and for each of its nonzeros the source:
    the position among the first ``n_src`` listed entries after the ``first`` (the stages'),
    -2 for an entry listed otherwise only (a constant one), -1 for none (the regularisation's
    diagonal alone). Entries listed twice meet on one nonzero: the regularisation's diagonal
    on a stage's, never two stages' (checked)."""
    r, c = np.concatenate(rows), np.concatenate(cols)
    sp_ = ca.Sparsity.triplet(nrow, ncol, r.tolist(), c.tolist())
    pos = _nz_index(sp_, r, c)
    src = np.full(sp_.nnz(), -1)
    stage = np.zeros(len(r), dtype=bool)
    stage[first:first + n_src] = True
    if len(np.unique(pos[stage])) != n_src:
        raise RuntimeError("the QP's stages share a nonzero")
    src[pos[stage]] = np.arange(n_src)
    others = pos[~stage]
    src[others[src[others] < 0]] = -2
    return sp_, src


def make_solver(name: str, ocp: OCP):
    if name == "rti":
        return RTISolver(ocp)
    if name == "ipopt":
        return IpoptSolver(ocp)
    raise UserError(f"unknown solver {name!r}: expected one of {', '.join(SOLVERS)}")


# --------------------------------------------------------------------------- controller

@dataclass
class StepLog:
    solve_s: float
    """The MPC step's wall time: guidance references, QP (or NLP) and projection; planning not included."""
    status: str
    ok: bool
    iterations: int
    a_solver: np.ndarray
    """The solver's own first input, before any projection (the fallback's on a failure)."""
    a_prev: np.ndarray
    """The input applied before this step: the reference of the rate limits."""
    inaccurate: bool = False
    feedback_s: float = 0.0
    """From the measurement to the input: embed the state, solve, project (and re-prepare if it had to)."""
    preparation_s: float = 0.0
    """After the input: shift, guidance references, linearisation and the QP's loading, for the next sample."""
    overrun: bool = False
    """The feedback phase overran ``budget_ms``: the shifted plan's input was applied."""
    prepared: bool = True
    """The QP had been prepared for this measurement (false at the start, a new waypoint or a new plan)."""


def input_violations(a: np.ndarray, a_prev: np.ndarray, settings: MPCSettings, params: VesselParams) -> dict:
    """Largest violation of each input constraint by the inputs ``a`` (k, 3) after ``a_prev`` (k, 3); 0 when all hold.

    The hard constraints are the bounds and the rate limits; ``coupling_m`` (the
    x_br-alpha coupling, which the OCP softens with an exact penalty) is reported
    beside them.
    """
    a, a_prev = np.atleast_2d(a), np.atleast_2d(a_prev)
    if len(a) == 0:
        return dict.fromkeys(("f_bounds_hz", "x_br_bounds_m", "alpha_bounds_rad", "rate_f_hz", "rate_x_br_m",
                              "rate_alpha_rad", "coupling_m"), 0.0)
    d = np.abs(a - a_prev)
    f, x_br, alpha = a.T
    a_max = math.radians(settings.alpha_max_deg)

    def worst(x: np.ndarray) -> float:
        return float(max(0.0, np.max(x)))

    return {
        "f_bounds_hz": worst(np.maximum(f - settings.f_max_hz, settings.f_min_hz - f)),
        "x_br_bounds_m": worst(np.maximum(x_br - params.l_fin_m, -x_br)),
        "alpha_bounds_rad": worst(np.abs(alpha) - a_max),
        "rate_f_hz": worst(d[:, 0] - settings.rates[0]),
        "rate_x_br_m": worst(d[:, 1] - settings.rates[1]),
        "rate_alpha_rad": worst(d[:, 2] - settings.rates[2]),
        "coupling_m": worst(coupling_excess(x_br, alpha, params)),
    }


HARD_CONSTRAINTS = ("f_bounds_hz", "x_br_bounds_m", "alpha_bounds_rad", "rate_f_hz", "rate_x_br_m", "rate_alpha_rad")


class PathMPC(FollowsProgress):
    """The MPC as a controller: ``mpc(t, s) -> a`` with sample time ``dt_s``, carrying its own course progress.

    It keeps the plan (warm start), the guidance, the waypoint progress and a
    log of every step, so it runs as a plain :class:`kbctrl.sim.Simulator`
    controller: each call advances the progress over the straight stretch from
    the position of the previous call, by the settings' ``waypoint_rule``, and
    ``finished`` turns true at the last waypoint. A failed solve never ends the
    run: the shifted previous plan's input is used (projected onto the
    constraints) and the failure is counted.

    Parameters
    ----------
    params : VesselParams
        The model the MPC predicts with.
    settings : MPCSettings
        Horizon, weights, limits and solver options (:func:`load_mpc_settings`).
    course : Course
        The waypoints to follow.
    solver : {"rti", "ipopt"}, optional
        Default: the settings' solver.
    rays : bool
        Keep x_br on the robot's ray positions.
    fidelity : {"paper", "coupled"}
        The prediction model; the minimum turning circle of the guidance is that model's.
    terms : CoupledTerms, optional
        The coupled model's terms.
    """

    def __init__(self, params: VesselParams, settings: MPCSettings, course, solver: str | None = None,
                 rays: bool = False, fidelity: str = "paper", terms: CoupledTerms | None = None):
        check_against_vessel(settings, params)
        self.params = params
        self.settings = settings
        self.course = course
        self.fidelity, self.terms = fidelity, terms
        self.dt_s = settings.dt_s
        self.ocp = build_ocp(settings, params, fidelity, terms)
        self.settings = settings = self.ocp.settings   # the horizon this model's (MPCSettings.for_model)
        self.current = np.array([settings.current_prior_north_m_s, settings.current_prior_east_m_s])
        """The current (north, east) the prediction assumes: an estimator's, or the settings' prior."""
        self.solver = make_solver(solver or settings.solver, self.ocp)
        self.rays = ray_positions(params) if rays else None
        self.guidance: G.Guidance | PlanGuidance
        if settings.guidance == "plan":
            self.guidance = PlanGuidance(course, settings.plan_limits(params, fidelity, terms), settings.u_ref_m_s,
                                         settings.tracking(params, fidelity, terms),
                                         settings.waypoint_rule)
        else:
            r_min = min_turn_radius(params, settings.alpha_max_deg, fidelity, terms)
            self.guidance = G.Guidance(course, settings.lookahead_m, r_min * settings.turn_margin,
                                       rule=settings.waypoint_rule)
        self.guidance.progress.final_gate = settings.waypoint_final_gate
        self.a_prev = np.array([0.0, settings.x_br_nominal_m, 0.0])
        self._rates = tuple(float(r) for r in settings.rates)
        if self.rays is not None:
            self.a_prev[1] = self.rays[np.argmin(np.abs(self.rays - settings.x_br_nominal_m))]
        self.w: np.ndarray | None = None
        self.logs: list[StepLog] = []
        self.failures = 0
        self.start_preparation_s: float | None = None
        """The wall time of :meth:`prepare_at` (s; None before any)."""
        self.stage: np.ndarray | None = None
        self._cost_gaps: list[tuple[float, float, float]] = []
        self._gap_samples: list[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = []
        self._reference: IpoptSolver | None = None
        self._last: tuple[float, np.ndarray] | None = None
        self._fail_steps: set[int] = set()
        o = self.ocp
        self._xy_idx = np.array([iz[:2] for iz in o.iz])
        self._psi_idx = np.array([iz[2] for iz in o.iz])
        dst = [o.iz[k] for k in range(o.N)] + [o.ia[k] for k in range(o.N - 1)] + [o.isl[k] for k in range(o.N - 1)]
        src = [o.iz[k + 1] for k in range(o.N)] + [o.ia[k + 1] for k in range(o.N - 1)] + \
            [o.isl[k + 1] for k in range(o.N - 1)]
        self._shift_dst, self._shift_src = np.concatenate(dst), np.concatenate(src)
        self._prepared: tuple[np.ndarray, tuple[int, int], np.ndarray] | None = None
        self._t_next: float | None = None
        self._pending: tuple | None = None
        """The last feedback's bookkeeping, left for after its input is out (:meth:`_settle`)."""
        self.last_step = math.inf
        """How far the last feedback's QP moved the plan's inputs, in rate limits (inf before the first);
        taken after its input is out, when the preparation starts (:meth:`_settle`)."""
        self.budget_overruns = 0
        """Feedback phases that overran ``budget_ms`` (the shifted plan's input was applied)."""

    @property
    def plan_events(self) -> list:
        """Every (re)plan of the planned-path guidance (:class:`kbctrl.mpc.tracking.PlanEvent`); [] for LOS."""
        return self.guidance.events if isinstance(self.guidance, PlanGuidance) else []

    def _plan_current(self) -> tuple[float, float]:
        """The current the plan is made for: the MPC's (the estimate) with plan_in_current, else the prior."""
        st = self.settings
        if st.plan_in_current:
            return float(self.current[0]), float(self.current[1])
        return st.current_prior_north_m_s, st.current_prior_east_m_s

    def planned_time_s(self, s: np.ndarray) -> float | None:
        """The planner's time for the whole course from state ``s`` (planning it now if not yet planned)."""
        if not isinstance(self.guidance, PlanGuidance):
            return None
        if self.guidance.plan is None:
            self.guidance.current_ne = self._plan_current()
            self.guidance.replan(0.0, np.asarray(s, dtype=float)[:3], "start")
        return self.guidance.planned_time_s

    # ---- the course's progress, as the controller sees it
    @property
    def progress(self) -> WaypointProgress:  # type: ignore[override]
        """The waypoint progress, its guidance's (:class:`kbctrl.mpc.progress.WaypointProgress`)."""
        return self.guidance.progress

    @property
    def qp_hot_start(self) -> dict | None:
        """The real-time iteration's QP hot starts (:attr:`RTISolver.qp_hot_start`); None for IPOPT."""
        return getattr(self.solver, "qp_hot_start", None)

    @property
    def qp_blasfeo(self) -> str | None:
        """The BLASFEO the real-time iteration's HPIPM runs on, one line; None for another solver."""
        return getattr(self.solver, "qp_blasfeo", None)

    def force_failure_at(self, steps) -> None:
        """Testing hook: make the solver report failure at these step numbers."""
        self._fail_steps = set(steps)

    def _initial_plan(self, s: np.ndarray) -> np.ndarray:
        o = self.ocp
        w = np.zeros(o.nw)
        z = np.r_[s, self.a_prev]
        for k in range(o.N + 1):
            w[o.iz[k]] = z
            if k < o.N:
                w[o.ia[k]] = self.a_prev
                z = np.r_[np.asarray(o.step(z[:NX], self.a_prev, o.p_vessel, self.current)).ravel(), self.a_prev]
        return w

    def _shift(self, w: np.ndarray) -> np.ndarray:
        """The plan moved one stage on; the last stage repeats (warm start for the next sample)."""
        out = w.copy()
        out[self._shift_dst] = w[self._shift_src]
        return out

    def __call__(self, t: float, s: np.ndarray) -> np.ndarray:
        """One sample: :meth:`feedback` on the measurement ``s`` at time ``t``, then :meth:`prepare` the next."""
        a = self.feedback(t, s)
        self.prepare()
        return a

    def feedback(self, t: float, s: np.ndarray) -> np.ndarray:
        """The feedback phase: the input for the measured state ``s`` at time ``t``, from the prepared QP.

        The waypoint progress is advanced on the measurement first. When no QP was
        prepared for this sample, or the preparation assumed another active waypoint
        or plan, the preparation is redone here on the measurement (and timed here);
        with ``rti_feedback: sensitivity`` or ``feedback_reprepare: false`` only when none
        was prepared: a QP prepared before the waypoint or the plan changed gives this
        sample's input (its references one sample old), and the next preparation takes
        the change.
        """
        s = np.asarray(s, dtype=float)
        t0 = time.perf_counter()
        self._settle()   # the last feedback's, where no preparation came between
        # The progress first: over the stretch swum since the last call (at the first, the start itself).
        t_last, xy_last = self._last if self._last is not None else (t, s[:2])
        self.progress.update(t_last, xy_last, t, s[:2])
        self._last = (t, s[:2].copy())
        prepared = self._prepared is not None and (self._prepared[1] == self._guidance_token()
                                                   or self.settings.rti_feedback == "sensitivity"
                                                   or not self.settings.feedback_reprepare)
        planning_s = 0.0
        if not prepared:
            # A preparation for this sample made its advanced-step iterations already: once redone for
            # another waypoint or plan, the feedback stays one QP.
            planning_s = self._prepare(t, s, advance=self._prepared is None)
        assert self._prepared is not None
        P, _, self.stage = self._prepared
        o = self.ocp
        z_init = np.concatenate((s, self.a_prev))
        w_bar = self.w
        assert w_bar is not None
        budget_s = 1e-3 * self.settings.budget_ms
        if len(self.logs) in self._fail_steps:
            w_new, info = w_bar, SolveInfo(False, "forced failure (test)", 0)
        else:
            w_new, info = self.solver.feedback(z_init, P, budget_s)
        overrun = budget_s > 0 and time.perf_counter() - t0 - planning_s > budget_s
        if overrun:
            # Past the deadline the solution is not there in time: the shifted plan's input is.
            w_new, info = w_bar, SolveInfo(True, "budget overrun: the shifted plan's input", info.iterations)
        elif not info.ok:
            self.failures += 1
        a_plan = w_new[o.ia[0]].copy()
        a = self.project(a_plan)
        lg = StepLog(0.0, info.status, info.ok, info.iterations, a_plan, self.a_prev.copy(), info.inaccurate,
                     overrun=overrun, prepared=prepared)
        self.logs.append(lg)
        if overrun:
            self.budget_overruns += 1
        self.a_prev = a
        # The rest waits until the input is out: the preparation starts with it (_settle).
        self._pending = (t, z_init, w_new, w_bar, P, info.ok and not overrun)
        self._prepared = None
        self._t_next = t + self.dt_s
        lg.feedback_s = lg.solve_s = time.perf_counter() - t0 - planning_s
        return a

    def _settle(self) -> None:
        """The last feedback's bookkeeping, after its input is out (the preparation's first part, or
        the next feedback's where no preparation came between): how far its QP moved the plan (the
        advanced-step preparation iterates further only after a large step), its cost-gap sample,
        and the plan shifted one sample on, HPIPM's multipliers with it (the next warm start)."""
        if self._pending is None:
            return
        t, z_init, w_new, w_bar, P, solved = self._pending
        self._pending = None
        self.last_step = input_step(self.ocp, w_new, w_bar)
        gap_every = self.settings.cost_gap_every
        if gap_every and solved and self.solver.name == "rti" and (len(self.logs) - 1) % gap_every == 0:
            P = P.copy()   # the measured initial state in place of the preparation's
            P[:NZ] = z_init
            self._sample_cost_gap(t, z_init, w_new, P)
        self.w = self._shift(w_new)
        self.solver.shift()

    def prepare(self) -> None:
        """The preparation phase, after the input is sent: the QP of the next sample, linearised at the shifted plan.

        The guidance is evaluated on the state the plan predicts for the next sample;
        the measured state then enters the QP only through its initial-value rows.
        """
        t0 = time.perf_counter()
        self._settle()
        if self.w is None or self._t_next is None:
            return
        o = self.ocp
        s_pred = self.w[o.iz[0]][:NX]
        planning_s = self._prepare(self._t_next, s_pred)
        if self.logs:
            lg = self.logs[-1]
            lg.preparation_s = time.perf_counter() - t0 - planning_s
            lg.solve_s = lg.feedback_s + lg.preparation_s

    def prepare_at(self, t: float, s: np.ndarray) -> None:
        """Prepare the QP of the sample at time ``t`` for the state ``s`` now, ahead of its feedback:
        the first sample's (the start plan included) while the vessel waits at its start.

        Its wall time, the QP solver's setup and the first plan included, is kept in
        :attr:`start_preparation_s` (the last call's): the time the controller needs before
        the mission's clock starts."""
        t0 = time.perf_counter()
        self._settle()
        self._prepare(t, np.asarray(s, dtype=float))
        self.start_preparation_s = time.perf_counter() - t0

    def _guidance_token(self) -> tuple[int, int]:
        """What a prepared QP depends on besides the state: the active waypoint and the plan."""
        return self.active, len(self.plan_events)

    def _prepare(self, t: float, s: np.ndarray, advance: bool = True) -> float:
        """Stage references at pose ``s`` and the QP at the shifted plan; returns the time spent planning (s).

        ``advance``: the advanced-step iterations after a large step, if due (the feedback's
        re-preparation of a sample already prepared makes none)."""
        o = self.ocp
        if self.w is None:
            self.w = self._initial_plan(s)
        w_bar = self.w
        xy_pred = w_bar[self._xy_idx]
        psi_pred = w_bar[self._psi_idx]
        psi_pred[0] = s[2]
        planning_s = 0.0
        if isinstance(self.guidance, PlanGuidance):
            g = self.guidance
            c_n, c_e = g.current_ne = self._plan_current()
            if g.settings.start_motion:   # surge through the water, the frame the plan is made in
                g.surge_m_s = float(s[3]) - (c_n * math.cos(float(s[2])) + c_e * math.sin(float(s[2])))
            planning_s = -g.planning_s
        stage = self.guidance.stage_params(xy_pred, s[:2], s[2], psi_pred, t_s=t)
        if isinstance(self.guidance, PlanGuidance):
            planning_s += self.guidance.planning_s   # every plan made in it, kept ones too
        P = o.parameters(np.concatenate((s, self.a_prev)), stage, current=self.current)
        self.solver.prepare(w_bar, P)
        n_iter = self.settings.advance_iterations
        if advance and n_iter and self.last_step >= self.settings.sqp_step_tol:
            # The sample's interior-point iterations so far (its feedback's) count against the budget.
            cap = self.settings.preparation_budget_iterations
            budget = cap - (self.logs[-1].iterations if self.logs else 0) if cap else None
            self.w = self.solver.advance(w_bar, P, n_iter, budget)
        self.solver.predict(P)
        self._prepared = (P, self._guidance_token(), stage)
        return planning_s

    # ---- how far the real-time iteration is from the converged NLP
    def rollout(self, z_init: np.ndarray, w: np.ndarray, P: np.ndarray) -> np.ndarray:
        """The plan ``w``'s inputs applied from ``z_init`` through the model: a point that meets the dynamics.

        Its slacks are the coupling's actual excess, so :attr:`OCP.cost` of it is the
        true cost of the input sequence the plan proposes.
        """
        o = self.ocp
        out = w.copy()
        z = z_init.copy()
        pv, c = o.p_vessel, P[-NC:]
        c_lim = self.params.coupling_limit_m
        for k in range(o.N):
            out[o.iz[k]] = z
            a = w[o.ia[k]]
            x_br, alpha = a[1], a[2]
            out[o.isl[k]] = np.maximum(0.0, coupling_terms(float(x_br), float(alpha), c_lim))
            z = np.r_[np.asarray(o.step(z[:NX], a, pv, c)).ravel(), a]
        out[o.iz[o.N]] = z
        return out

    def _sample_cost_gap(self, t: float, z_init: np.ndarray, w_rti: np.ndarray, P: np.ndarray) -> None:
        """Keep the sample; its NLP is solved when :attr:`cost_gaps` is first read, after the steps."""
        self._gap_samples.append((t, z_init.copy(), w_rti.copy(), P.copy()))

    @property
    def cost_gaps(self) -> list[tuple[float, float, float]]:
        """(t, RTI plan's cost, converged NLP's cost) at every ``cost_gap_every``-th step.

        The NLPs (IPOPT from the RTI plan rolled out through the model) are solved here, when
        the figures are asked for, not between the steps: each is stateless, so the figures are
        the same, and the steps' own times are not taken beside IPOPT's (which had evicted the
        caches the next steps ran in).
        """
        while self._gap_samples:
            t, z_init, w_rti, P = self._gap_samples.pop(0)
            if self._reference is None:
                self._reference = IpoptSolver(self.ocp)
            w_roll = self.rollout(z_init, w_rti, P)
            j_rti = float(self.ocp.cost(w_roll, P))
            w_opt, info = self._reference.solve(w_roll, P)
            if info.ok and not info.inaccurate:
                self._cost_gaps.append((t, j_rti, float(self.ocp.cost(w_opt, P))))
        return self._cost_gaps

    def project(self, a: np.ndarray) -> np.ndarray:
        """The nearest input that meets the bounds, the rate limits and the coupling exactly.

        With ``rays`` x_br is rounded to the nearest reachable ray, with ``f_step_hz`` f to the
        nearest reachable step (the OCP relaxes both; this rounds).
        """
        s, p = self.settings, self.params
        # Plain floats: three numbers, where numpy's per-call overhead would be most of the time.
        f_prev, x_prev, alpha_prev = self.a_prev.tolist()
        f_a, x_a, alpha_a = np.asarray(a, dtype=float).tolist()
        r_f, r_x, r_alpha = self._rates
        f_lo, f_hi = max(s.f_min_hz, f_prev - r_f), min(s.f_max_hz, f_prev + r_f)
        f = min(max(f_a, f_lo), f_hi)
        if s.f_step_hz > 0:
            # The firmware's steps: the nearest step the bounds and the rate limit allow (the previous
            # input is on a step, so one always is).
            k_lo, k_hi = math.ceil(f_lo / s.f_step_hz - 1e-9), math.floor(f_hi / s.f_step_hz + 1e-9)
            if k_lo <= k_hi:
                f = float(min(max(round(f / s.f_step_hz), k_lo), k_hi) * s.f_step_hz)
        a_lim = math.radians(s.alpha_max_deg)
        alpha_lo, alpha_hi = max(-a_lim, alpha_prev - r_alpha), min(a_lim, alpha_prev + r_alpha)
        # The smallest |alpha| the rate limit allows bounds x_br through the coupling; the
        # previous input was feasible, so this bound is never below the previous x_br.
        least = min(abs(alpha_lo), abs(alpha_hi)) if alpha_lo * alpha_hi > 0 else 0.0
        x_hi = min(p.l_fin_m, x_prev + r_x)
        if least > 0:
            x_hi = min(x_hi, p.coupling_limit_m / math.tan(least))
        x_lo = max(0.0, x_prev - r_x)
        x_br = min(max(x_a, x_lo), x_hi)
        if self.rays is not None:
            reachable = self.rays[(self.rays >= x_lo - 1e-12) & (self.rays <= x_hi + 1e-12)]
            if reachable.size:
                x_br = float(reachable[np.argmin(np.abs(reachable - x_br))])
        bound = math.atan2(p.coupling_limit_m, x_br)
        alpha = min(max(alpha_a, max(alpha_lo, -bound)), min(alpha_hi, bound))
        return np.array([f, x_br, alpha])
