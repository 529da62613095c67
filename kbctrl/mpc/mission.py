"""A course run: the MPC in closed loop with the simulated vessel, and what came of it.

The MPC runs at its sample time as a plain controller that carries its own
waypoint progress; between samples the plant is integrated by the simulator at
0.01 s with the input held. The run ends when the controller has passed its
last waypoint, or at the time limit.

What the summary reports is judged on the plant's true path, not on what the
controller believed: a waypoint counts as reached when the true path (every
0.01 s) meets it by the settings' rule (circle or gate), and the run is
finished only if the true path met every waypoint in order. With sensor noise
the two can differ; ``controller_reached_at_s`` is the controller's own view.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from kbctrl.io import atomic_write_text, write_json
from kbctrl.model.dynamics import STATE_NAMES
from kbctrl.model.params import VesselParams
from kbctrl.mpc.course import Course
from kbctrl.mpc.nmpc import HARD_CONSTRAINTS, MPCSettings, PathMPC, input_violations, load_mpc_settings
from kbctrl.mpc.progress import WaypointProgress
from kbctrl.sim.simulator import SimResult, Simulator

if TYPE_CHECKING:
    from kbctrl.mpc.estimator import EKFObserver


def default_t_max_s(course: Course, settings: MPCSettings, planned_time_s: float | None = None) -> float:
    """Time limit: two and a half times the course at cruise speed, plus a minute to start and turn.

    With a plan, at least twice the planned time plus a minute: a tight course's feasible path
    can be several times as long as its waypoints' polyline.
    """
    limit = 2.5 * course.length_m / settings.u_ref_m_s + 60.0
    return limit if planned_time_s is None else max(limit, 2.0 * planned_time_s + 60.0)


def replanned_t_max_s(limit_s: float, first_limit_s: float, t_s: float, planned_time_s: float) -> float:
    """The default time limit after a replan at ``t_s`` whose plan takes ``planned_time_s``: at least
    twice that plan plus a minute from the replan, as :func:`default_t_max_s` gives the first plan,
    but never more than twice the first limit (a run that keeps replanning still ends)."""
    return min(max(limit_s, t_s + 2.0 * planned_time_s + 60.0), 2.0 * first_limit_s)


def plan_summary(plan_events: Sequence, missed_approaches: int, aborted_approaches: int = 0,
                 kept_plans: int = 0) -> dict:
    """The summary JSON's keys of the plans, of ``kbctrl mpc`` and ``kbctrl link`` alike: ``replans``,
    ``missed_approaches`` (waypoints passed outside their circle, and re-approached),
    ``aborted_approaches`` (approaches replanned before the waypoint, the prediction passing
    outside its circle: ``plan_abort_stages``), ``kept_plans`` (replans for a waypoint reached
    early that were no faster than the rest of the plan, which was kept) and ``plan_events``
    (each (re)plan's time, reason, first waypoint, wall time, planned time and backing length)."""
    return {"replans": max(0, len(plan_events) - 1),
            "missed_approaches": missed_approaches,
            "aborted_approaches": aborted_approaches,
            "kept_plans": kept_plans,
            "plan_events": [{"t_s": e.t_s, "reason": e.reason, "from_waypoint": e.from_waypoint,
                             "plan_ms": 1e3 * e.plan_s, "planned_time_s": e.planned_time_s,
                             "reverse_length_m": e.reverse_length_m} for e in plan_events]}


T_MAX_HELP = ("time limit in s, hard (default: 2.5 times the course at u_ref, at least twice the plan, plus a "
              "minute; extended at each replan, up to twice that)")
"""The ``--t-max`` flag's help, of ``kbctrl mpc`` and ``kbctrl link`` alike."""


class TimeLimit:
    """A run's time limit (s), as the in-process mission and the topside link keep it alike.

    An explicit limit (``explicit_s``) is hard. Without one the limit is
    :func:`default_t_max_s` of the first plan, and each replan extends it by
    :func:`replanned_t_max_s` (:meth:`extend`, after every sample, with the controller's
    plan events).
    """

    def __init__(self, explicit_s: float | None, course: Course, settings: MPCSettings,
                 planned_time_s: float | None, plan_events: Sequence = ()):
        self.adaptive = explicit_s is None
        self.s = float(explicit_s) if explicit_s is not None else default_t_max_s(course, settings, planned_time_s)
        self.first_s = self.s
        self._seen = len(plan_events)

    def extend(self, plan_events: Sequence) -> bool:
        """Take the replans among ``plan_events`` since the last call; True when the limit moved."""
        before = self.s
        if self.adaptive:
            for e in plan_events[self._seen:]:
                self.s = replanned_t_max_s(self.s, self.first_s, e.t_s, e.planned_time_s)
        self._seen = len(plan_events)
        return self.s != before


@dataclass
class MissionResult:
    """One course run. ``log_*`` arrays have a row per MPC step; ``trajectory`` is the plant at 0.01 s."""

    course: Course
    settings: MPCSettings
    params: VesselParams
    solver: str
    finished: bool
    reached_at_s: list[float]
    log_t_s: np.ndarray
    log_states: np.ndarray
    log_inputs: np.ndarray
    log_cte_m: np.ndarray
    log_active: np.ndarray
    log_solve_s: np.ndarray
    log_status: list[str]
    log_ok: np.ndarray
    log_stage_cost: np.ndarray
    trajectory: SimResult
    t_max_s: float
    violations: dict = field(default_factory=dict)
    """Each constraint's largest violation by the solver's own first inputs, before projection."""
    applied_violations: dict = field(default_factory=dict)
    """The same for the inputs applied to the plant, after projection."""
    controller_reached_at_s: list[float] = field(default_factory=list)
    log_inaccurate: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    cost_gaps: list = field(default_factory=list)
    """(t, cost of the RTI plan's inputs, converged NLP's cost) at sampled steps."""
    plan_events: list = field(default_factory=list)
    """Every (re)plan (:class:`kbctrl.mpc.tracking.PlanEvent`); empty for the waypoint LOS guidance."""
    missed_approaches: int = 0
    aborted_approaches: int = 0
    kept_plans: int = 0
    plans: list = field(default_factory=list)
    """The plans, first to last (:class:`kbctrl.plan.planner.CoursePlan`)."""
    reference_plan_time_s: float | None = None
    """With the LOS guidance: the planner's time for the course (the MPC's limits and margin), for comparison."""
    log_feedback_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    log_preparation_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    log_prepared: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    log_overrun: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    start_preparation_s: float | None = None
    """The wall time of the first sample's preparation before the start (s; see
    :attr:`kbctrl.mpc.nmpc.PathMPC.start_preparation_s`)."""
    observer: EKFObserver | None = None
    fidelity: str = "paper"
    """The MPC's model."""
    plant_fidelity: str = "paper"
    plant_terms: dict | None = None
    """The coupled plant's CoupledTerms (None for the paper fidelity)."""
    qp_hot_start: dict | None = None
    """HPIPM's hot starts: solves started hot, and hot solves that failed and were redone cold
    (None where the QP solver does not hot-start)."""
    qp_blasfeo: str | None = None
    """The BLASFEO HPIPM ran on (:attr:`kbctrl.mpc.nmpc.PathMPC.qp_blasfeo`; None for another QP solver)."""

    def estimator_report(self) -> dict:
        return {"kind": "truth"} if self.observer is None else self.observer.report()

    @property
    def time_s(self) -> float:
        return self.reached_at_s[-1] if self.finished else float(self.trajectory.t_s[-1])

    def summary(self) -> dict:
        ms = 1e3 * self.log_solve_s
        stats = time_stats_ms
        return {
            "course": self.course.name,
            "solver": self.solver,
            "fidelity": self.fidelity,
            "plant_fidelity": self.plant_fidelity,
            "plant_terms": self.plant_terms,
            "finished": self.finished,
            "waypoints_reached": len(self.reached_at_s),
            "waypoints_total": self.course.n,
            "time_s": self.time_s,
            "t_max_s": self.t_max_s,
            "reached_at_s": self.reached_at_s,
            "cte_rms_m": float(np.sqrt(np.mean(self.log_cte_m ** 2))),
            "cte_max_m": float(np.max(np.abs(self.log_cte_m))),
            "energy_j": float(self.trajectory.energy_j[-1]),
            "closed_loop_cost": float(np.sum(self.log_stage_cost) * self.settings.dt_s),
            "solve_ms": stats(ms),
            "feedback_ms": stats(1e3 * self.log_feedback_s),
            "preparation_ms": stats(1e3 * self.log_preparation_s),
            "unprepared_steps": int(np.sum(~self.log_prepared)),
            "start_preparation_ms": None if self.start_preparation_s is None else 1e3 * self.start_preparation_s,
            "rti_feedback": self.settings.rti_feedback,
            "sensitivity_feedbacks": int(sum(st == "sensitivity" for st in self.log_status)),
            "budget_ms": self.settings.budget_ms or None,
            "budget_overruns": int(np.sum(self.log_overrun)),
            "solver_failures": int(np.sum(~self.log_ok)),
            "n_steps": int(len(self.log_t_s)),
            "horizon": self.settings.horizon,
            "horizon_s": self.settings.horizon * self.settings.dt_s,
            "dt_s": self.settings.dt_s,
            "max_constraint_violation": max(self.violations[k] for k in HARD_CONSTRAINTS),
            "constraint_violation": self.violations,
            "applied_constraint_violation": max(self.applied_violations[k] for k in HARD_CONSTRAINTS),
            "applied_constraint_violations": self.applied_violations,
            "solver_inaccurate": int(np.sum(self.log_inaccurate)),
            "qp_hot_start": self.qp_hot_start,
            "qp_blasfeo": self.qp_blasfeo,
            "rti_cost_gap": self.cost_gap_summary(),
            "controller_reached_at_s": self.controller_reached_at_s,
            "waypoint_rule": self.settings.waypoint_rule,
            "waypoint_final_gate": self.settings.waypoint_final_gate,
            "guidance": self.settings.guidance,
            "planned_time_s": (self.plan_events[0].planned_time_s if self.plan_events
                               else self.reference_plan_time_s),
            **plan_summary(self.plan_events, self.missed_approaches, self.aborted_approaches, self.kept_plans),
        }

    def cost_gap_summary(self) -> dict | None:
        """The RTI plan's open-loop cost against the converged NLP's at the same states: relative gap, median and p95.

        Both costs are of trajectories that meet the dynamics (the RTI plan's inputs
        are rolled out through the model), at the same state and references; a
        negative gap means the one-iteration plan found a better local optimum
        than IPOPT from that warm start. None for the IPOPT solver or when unsampled.
        """
        if not self.cost_gaps:
            return None
        rti = np.array([g[1] for g in self.cost_gaps])
        nlp = np.array([g[2] for g in self.cost_gaps])
        rel = (rti - nlp) / np.maximum(np.abs(nlp), 1e-9)
        # Where the plan sails on its references both costs are near zero and the relative gap is
        # large on a tiny difference: the absolute gap and the NLP's own cost say which it is.
        gap = rti - nlp
        return {"median": float(np.median(rel)), "p95": float(np.percentile(rel, 95)), "max": float(np.max(rel)),
                "samples": int(len(rel)), "every_steps": self.settings.cost_gap_every,
                "abs_median": float(np.median(gap)), "abs_p95": float(np.percentile(gap, 95)),
                "nlp_cost_median": float(np.median(nlp))}

    def log_columns(self) -> dict[str, np.ndarray]:
        cols = {"t_s": self.log_t_s}
        for name, unit, col in zip(STATE_NAMES, ("m", "m", "rad", "m_s", "m_s", "rad_s"), self.log_states.T):
            cols[f"{name}_{unit}"] = col
        cols.update({"f_hz": self.log_inputs[:, 0], "x_br_m": self.log_inputs[:, 1], "alpha_rad": self.log_inputs[:, 2],
                     "cross_track_m": self.log_cte_m, "active_waypoint": self.log_active,
                     "solve_ms": 1e3 * self.log_solve_s, "solver_ok": self.log_ok.astype(float)})
        return cols

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """log.csv (per MPC step, with the solver status), trajectory.csv (0.01 s) and summary.json."""
        out = Path(out_dir)
        cols = self.log_columns()
        names = list(cols)
        lines = [",".join(names + ["solver_status"])]
        for k in range(len(self.log_t_s)):
            lines.append(",".join(f"{cols[n][k]:.10g}" for n in names) + f",{self.log_status[k].replace(',', ';')}")
        paths = {"log": atomic_write_text(out / "log.csv", "\n".join(lines) + "\n"),
                 "trajectory": self.trajectory.to_csv(out / "trajectory.csv"),
                 "summary": write_json(out / "summary.json", self.summary())}
        return paths


def run_mission(params: VesselParams, course: Course, settings: MPCSettings | None = None, solver: str | None = None,
                t_max_s: float | None = None, rays: bool = False, plant: Simulator | None = None,
                mpc: PathMPC | None = None, sensor=None,
                on_step: Callable[[float, PathMPC], None] | None = None,
                fidelity: str = "paper") -> MissionResult:
    """Steer the simulated vessel through ``course`` with the MPC.

    Parameters
    ----------
    params : VesselParams
        The controller's model and, unless ``plant`` is given, the plant.
    course : Course
        The waypoints (:func:`kbctrl.mpc.course.load_course`, :meth:`Course.from_waypoints`).
    settings : MPCSettings, optional
        The MPC's settings; default the shipped mpc.yaml, checked against ``params``.
    fidelity : {"paper", "coupled"}
        The model fidelity of the MPC and, unless ``plant`` is given, of the plant
        (coupled: all of :class:`kbctrl.model.CoupledTerms` on).
    plant : Simulator, optional
        A plant that differs from the model (parameters, fidelity, current).
    mpc : PathMPC, optional
        A prepared controller (e.g. with a forced failure for testing); its own fidelity counts.
    sensor : observer, optional
        What the MPC sees (kbctrl.mpc.estimator.EKFObserver): without one it reads the true state.
        With an observer that estimates the current, the MPC predicts with its estimate.
    on_step : callable, optional
        Called after every MPC step with (t, mpc), e.g. for a progress bar.
    t_max_s : float, optional
        The time limit (s). Default: :func:`default_t_max_s`, extended at each replan by
        :func:`replanned_t_max_s`; the summary's ``t_max_s`` is the limit the run ended with.
    """
    settings = settings if settings is not None else (mpc.settings if mpc is not None
                                                      else load_mpc_settings(params=params))
    mpc = mpc or PathMPC(params, settings, course, solver=solver, rays=rays, fidelity=fidelity)
    settings = mpc.settings   # as the controller runs them (its model's horizon: MPCSettings.for_model)
    plant = plant or Simulator(params, fidelity)
    s = np.array([course.start_xy_m[0], course.start_xy_m[1], course.start_psi_rad, 0.0, 0.0, 0.0])
    # (the first plan, for the default limit, is made here only without an explicit limit: with one
    # it is made at the first sample, for the current the estimator then gives). Steering on an
    # estimate, its waypoints count with the margin of the first fix's spread from the first plan on.
    if sensor is not None:
        mpc.progress.margin_m = settings.waypoint_margin_sigma * sensor.position_sigma_m
    limit = TimeLimit(t_max_s, course, settings, mpc.planned_time_s(s) if t_max_s is None else None,
                      mpc.plan_events)
    n_sub = int(round(settings.dt_s / plant.dt_s))
    n_max = int(math.ceil(limit.s / settings.dt_s))
    s = np.array([course.start_xy_m[0], course.start_xy_m[1], course.start_psi_rad, 0.0, 0.0, 0.0])
    a0 = mpc.a_prev.copy()
    plant.reset(a0)
    states = [s[None, :]]
    inputs: list[np.ndarray] = []
    log: dict[str, list] = {"t": [], "s": [], "a": [], "cte": [], "active": [], "cost": []}

    def measure(t: float, s: np.ndarray) -> np.ndarray:
        """What the MPC sees of the state ``s`` at time ``t`` (its observer's estimate, and its current)."""
        if sensor is None:
            return s
        s_hat, c_hat = sensor.estimate(t, s, plant.current_at(s[0], s[1]))
        if sensor.estimate_current:
            mpc.current = c_hat
        # A waypoint counts for the controller only waypoint_margin_sigma standard deviations
        # of its position estimate inside the circle, so that the true path is inside too.
        mpc.progress.margin_m = settings.waypoint_margin_sigma * sensor.position_sigma_m
        return s_hat

    # The first sample's preparation (the QP solver's setup, the first plan and the first QP) while
    # the vessel waits at its start, before the mission's clock starts, as kbctrl.link does with a
    # robot: its time is the summary's start_preparation_ms, and the first step is a feedback like
    # any other. The first sample's measurement is its own.
    s_first = measure(0.0, s)
    mpc.prepare_at(0.0, s_first)
    k = 0
    while k < n_max and not mpc.finished:
        t = k * settings.dt_s
        a_before = mpc.a_prev.copy()
        a = mpc(t, s_first if k == 0 else measure(t, s))
        if sensor is not None:
            sensor.applied(a)
        if mpc.finished:
            break   # the controller's last waypoint was passed on the way to this sample
        active = mpc.active
        log["t"].append(t)
        log["s"].append(s)
        log["a"].append(a)
        log["active"].append(active)
        log["cte"].append(float(course.cross_track_m(active, s[:2])[0]))
        assert mpc.stage is not None  # set by the call above
        log["cost"].append(mpc.ocp.stage_cost(np.r_[s, a_before], a, mpc.stage[0], mpc.current))
        traj = plant.advance(s, a, n_sub)
        states.append(traj)
        applied = plant.last_inputs
        assert applied is not None  # set by advance
        inputs.append(applied)
        s = traj[-1]
        k += 1
        if limit.extend(mpc.plan_events):
            # A replan: the default limit allows for the new plan (up to twice the first limit).
            n_max = int(math.ceil(limit.s / settings.dt_s))
        if on_step is not None:
            on_step(t + settings.dt_s, mpc)
    all_states = np.vstack(states)
    all_inputs = np.vstack(inputs + [inputs[-1][-1:]]) if inputs else np.tile(a0, (1, 1))
    t_plant = np.arange(len(all_states)) * plant.dt_s
    trajectory = plant.result(t_plant, all_states, all_inputs)
    # The judge: the same rule on the plant's true path, every 0.01 s.
    judge = WaypointProgress(course.waypoints_m, course.radii_m, settings.waypoint_rule,
                             gate_directions=mpc.progress.gate_directions.copy()
                             if mpc.progress.gate_directions is not None else None,
                             start_m=np.asarray(course.start_xy_m))
    judge.update(0.0, all_states[0, :2], 0.0, all_states[0, :2])
    judge.update_path(t_plant, all_states[:, :2])
    log_inputs = np.array(log["a"]).reshape(-1, 3)
    steps = mpc.logs[:len(log["t"])] if len(mpc.logs) > len(log["t"]) else mpc.logs
    solved = [lg for lg in steps if lg.ok]
    a_solver = np.array([lg.a_solver for lg in solved]).reshape(-1, 3)
    a_prev = np.array([lg.a_prev for lg in solved]).reshape(-1, 3)
    applied_prev = np.vstack([a0, log_inputs[:-1]]) if len(log_inputs) else log_inputs
    return MissionResult(
        course=course, settings=settings, params=mpc.params, solver=mpc.solver.name, finished=judge.finished,
        reached_at_s=list(judge.reached_at_s), log_t_s=np.array(log["t"]), log_states=np.array(log["s"]),
        log_inputs=log_inputs, log_cte_m=np.array(log["cte"]), log_active=np.array(log["active"], dtype=float),
        log_solve_s=np.array([lg.solve_s for lg in steps]), log_status=[lg.status for lg in steps],
        log_feedback_s=np.array([lg.feedback_s for lg in steps]),
        log_preparation_s=np.array([lg.preparation_s for lg in steps]),
        log_prepared=np.array([lg.prepared for lg in steps], dtype=bool),
        log_overrun=np.array([lg.overrun for lg in steps], dtype=bool),
        start_preparation_s=mpc.start_preparation_s,
        log_ok=np.array([lg.ok for lg in steps]), log_stage_cost=np.array(log["cost"]), trajectory=trajectory,
        t_max_s=limit.s, violations=input_violations(a_solver, a_prev, settings, mpc.params),
        applied_violations=input_violations(log_inputs, applied_prev, settings, mpc.params),
        controller_reached_at_s=list(mpc.reached_at_s), log_inaccurate=np.array([lg.inaccurate for lg in steps]),
        cost_gaps=list(mpc.cost_gaps), plan_events=list(mpc.plan_events),
        missed_approaches=getattr(mpc.guidance, "missed_approaches", 0),
        aborted_approaches=getattr(mpc.guidance, "aborted_approaches", 0),
        kept_plans=getattr(mpc.guidance, "kept_plans", 0),
        plans=list(getattr(mpc.guidance, "plans", [])), reference_plan_time_s=_reference_plan_time(mpc, course),
        observer=sensor,
        fidelity=mpc.fidelity, plant_fidelity=plant.model.fidelity,
        plant_terms=None if plant.model.terms is None else dataclasses.asdict(plant.model.terms),
        qp_hot_start=mpc.qp_hot_start, qp_blasfeo=mpc.qp_blasfeo)


def time_stats_ms(ms) -> dict:
    """Median, p95, p99 and max of a run's times (ms)."""
    ms = np.asarray(ms, dtype=float)
    if len(ms) == 0:
        return {"median": None, "p95": None, "p99": None, "max": None}
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
            "p99": float(np.percentile(ms, 99)), "max": float(np.max(ms))}


def _reference_plan_time(mpc: PathMPC, course: Course) -> float | None:
    """The planner's time for the course from its start, for a run whose guidance made no plan."""
    if mpc.plan_events:
        return None
    from kbctrl.plan.planner import plan_course
    st = mpc.settings
    limits = st.plan_limits(mpc.params, mpc.fidelity, mpc.terms)
    start = (*course.start_xy_m, course.start_psi_rad)
    reverse = st.plans_reverse(mpc.params, mpc.fidelity, mpc.terms)
    return plan_course(start, course.waypoints_m, limits, headings=st.plan_headings, reverse=reverse).time_s
