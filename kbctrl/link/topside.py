"""The topside: the planner, the MPC and the estimator at their sample time, against a robot on a link.

The loop runs on the robot's clock. The mission starts at the robot time of the newest
state message once the first plan and the first QP are prepared (the robot holds its stop at
the start until then); sample k is due at mission time k dt (the MPC's sample time). At each
sample the topside waits for the robot's state of that instant (the robot sends its
state every 0.1 s, on its own integration grid), runs the estimator when the state
messages do not carry the whole state (an EKF on the measured position, heading and
yaw rate), runs the MPC's feedback phase on it and sends the command with a new
sequence number; then the MPC prepares the next sample's QP while the robot swims. Between
commands it sends heartbeats. Round trips are measured on the robot's acknowledgements
and heartbeat echoes, in wall-clock time.

Failsafe: when nothing has come from the robot for ``link_timeout_s`` (lost link), when
the sample's state has not come ``stale_s`` after it was due (stale sensor data), or
when the MPC cannot solve the step (the solver reports a failure, or raises), the
topside commands the stop (f = 0, fin straight) with a new sequence number, counts one
failsafe stop and records why. It never repeats an old command: every command line is
computed at its sample, from a state no older than ``stale_s``.

The run ends when the MPC has passed its last waypoint, at the time limit
(:func:`kbctrl.mpc.mission.default_t_max_s`, extended at each replan as in the in-process
mission, unless ``--t-max`` gives one), or after the link has been lost for
``abort_s``; then the topside sends a final stop.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from kbctrl.comms.clock import Clock
from kbctrl.comms.protocol import (
    SEQ_MOD,
    Ack,
    Command,
    Error,
    Fix,
    Heartbeat,
    ProtocolError,
    State,
    decode,
    quantised,
    seq_next,
)
from kbctrl.comms.transport import Transport, wait_readable
from kbctrl.errors import UserError
from kbctrl.io import atomic_write_text, write_json
from kbctrl.model.dynamics import NX
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams
from kbctrl.mpc.course import Course
from kbctrl.mpc.estimator import EKFObserver
from kbctrl.mpc.mission import TimeLimit, plan_summary, time_stats_ms
from kbctrl.mpc.nmpc import MPCSettings, PathMPC
from kbctrl.mpc.progress import WaypointProgress
from kbctrl.sim.simulator import SimResult, Simulator

DEFAULT_NOISE = {"position_m": 0.10, "heading_deg": 1.0, "yaw_rate_deg_s": 0.2}
"""The sensor noise the EKF assumes when none is given (configs/campaigns/noise.yaml's)."""


@dataclass(frozen=True)
class LinkSettings:
    """The topside's timeouts (simulated seconds unless named wall).

    Attributes
    ----------
    stale_s : float
        A sample's state that has not come this long after it was due is stale: stop.
    link_timeout_s : float
        Nothing at all from the robot for this long: the link is lost, stop.
    heartbeat_s : float
        Send a heartbeat when nothing has been sent for this long.
    abort_s : float
        End the run when the link has been lost for this long.
    connect_wall_s : float
        Wall-clock seconds to wait for the robot's first state message.
    """

    stale_s: float = 0.5
    link_timeout_s: float = 1.0
    heartbeat_s: float = 0.1
    abort_s: float = 10.0
    connect_wall_s: float = 30.0


class _Measured:
    """A sensor for the EKF whose measurement is the one the robot sent (EKFObserver measures through it)."""

    def __init__(self, noise: dict):
        self.position_m = noise["position_m"]
        self.heading_deg = noise["heading_deg"]
        self.yaw_rate_deg_s = noise["yaw_rate_deg_s"]
        self.y = np.zeros(4)

    @property
    def sigma(self) -> np.ndarray:
        return np.array([self.position_m, self.position_m, math.radians(self.heading_deg),
                         math.radians(self.yaw_rate_deg_s)])

    def measure(self, s: np.ndarray) -> np.ndarray:
        return self.y.copy()


@dataclass
class _Received:
    """A state message as the topside keeps it: the message, its local arrival (sim s) and the unwrapped heading."""

    msg: State
    t_local: float
    psi: float


@dataclass
class LinkResult:
    """One run over the link: the per-sample log, the robot's reported states and the link's statistics."""

    course: Course
    settings: MPCSettings
    params: VesselParams
    solver: str
    fidelity: str
    robot_url: str
    tracker_url: str | None
    time_scale: float
    estimator: str
    t_max_s: float
    ended: str
    steps: list[dict]
    trajectory: SimResult
    reached_at_s: list[float]
    finished: bool
    controller_reached_at_s: list[float]
    rtt_wall_s: list[float]
    messages_lost: dict
    failsafe: list[dict]
    counts: dict
    planned_time_s: float | None = None
    plan_events: list = field(default_factory=list)
    """The controller's (re)plans (:class:`kbctrl.mpc.tracking.PlanEvent`)."""
    missed_approaches: int = 0
    aborted_approaches: int = 0
    kept_plans: int = 0
    qp_hot_start: dict | None = None
    """HPIPM's hot starts (:attr:`kbctrl.mpc.nmpc.PathMPC.qp_hot_start`)."""
    qp_blasfeo: str | None = None
    """The BLASFEO HPIPM ran on (:attr:`kbctrl.mpc.nmpc.PathMPC.qp_blasfeo`)."""
    start_preparation_s: float | None = None
    """The first sample's preparation, made while the robot held its stop at the start (s)."""
    bytes_up: int = 0
    bytes_down: int = 0
    duration_s: float = 0.0
    state_ages_s: list[float] = field(default_factory=list)
    robot_t0_s: float = 0.0
    clock_rate: float | None = None
    """The robot's seconds per topside second (1 when both run at the same time scale)."""
    """The robot's time at the mission's start (the mission's times are the robot's minus this)."""

    @property
    def time_s(self) -> float:
        return self.reached_at_s[-1] if self.finished else float(self.trajectory.t_s[-1])

    def summary(self) -> dict:
        def timed(key: str) -> list[float]:
            return [st[key] for st in self.steps if st.get(key) is not None]
        cte = np.array([st["cross_track_m"] for st in self.steps if st["cross_track_m"] is not None] or [0.0])
        rtt = 1e3 * np.array(self.rtt_wall_s) if self.rtt_wall_s else None
        ages = 1e3 * np.array(self.state_ages_s) if self.state_ages_s else None

        def stats(x: np.ndarray | None, scale: float = 1.0) -> dict | None:
            if x is None:
                return None
            return {"median": float(np.median(x)) * scale, "p99": float(np.percentile(x, 99)) * scale,
                    "max": float(np.max(x)) * scale, "samples": int(len(x))}
        span = max(self.duration_s, 1e-9)
        return {
            "course": self.course.name,
            "solver": self.solver,
            "fidelity": self.fidelity,
            "robot": self.robot_url,
            "tracker": self.tracker_url,
            "time_scale": self.time_scale,
            "estimator": self.estimator,
            "ended": self.ended,
            "finished": self.finished,
            "waypoints_reached": len(self.reached_at_s),
            "waypoints_total": self.course.n,
            "time_s": self.time_s,
            "t_max_s": self.t_max_s,
            "reached_at_s": self.reached_at_s,
            "controller_reached_at_s": self.controller_reached_at_s,
            "cte_rms_m": float(np.sqrt(np.mean(cte ** 2))),
            "cte_max_m": float(np.max(np.abs(cte))),
            "energy_j": float(self.trajectory.energy_j[-1]),
            "solve_ms": time_stats_ms(timed("solve_ms")),
            "feedback_ms": time_stats_ms(timed("feedback_ms")),
            "preparation_ms": time_stats_ms(timed("preparation_ms")),
            "start_preparation_ms": None if self.start_preparation_s is None else 1e3 * self.start_preparation_s,
            "solver_failures": sum(1 for st in self.steps if st["solver_ok"] is False),
            "qp_hot_start": self.qp_hot_start,
            "qp_blasfeo": self.qp_blasfeo,
            "n_steps": len(self.steps),
            "horizon": self.settings.horizon,
            "dt_s": self.settings.dt_s,
            "waypoint_rule": self.settings.waypoint_rule,
            "waypoint_final_gate": self.settings.waypoint_final_gate,
            "guidance": self.settings.guidance,
            "planned_time_s": self.planned_time_s,
            **plan_summary(self.plan_events, self.missed_approaches, self.aborted_approaches, self.kept_plans),
            "robot_t0_s": self.robot_t0_s,
            "clock_rate": self.clock_rate,
            "link_latency_ms": stats(rtt),
            "link_latency_sim_ms": stats(rtt, self.time_scale),
            "state_age_ms": stats(ages),
            "messages_lost": sum(self.messages_lost.values()),
            "messages_lost_detail": self.messages_lost,
            "failsafe_stops": len(self.failsafe),
            "failsafe_reasons": self.failsafe,
            **self.counts,
            "uplink_bytes_per_s": self.bytes_up / span,
            "downlink_bytes_per_s": self.bytes_down / span,
        }

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """trajectory.csv (every state message, the columns of kbctrl.mpc's), log.csv (per sample), summary.json."""
        out = Path(out_dir)
        names = ["t_s", "x_m", "y_m", "psi_rad", "u_m_s", "v_m_s", "r_rad_s", "f_hz", "x_br_m", "alpha_rad",
                 "cross_track_m", "active_waypoint", "solve_ms", "feedback_ms", "solver_ok", "seq", "state_age_ms",
                 "failsafe"]
        lines = [",".join(names + ["status"])]
        for st in self.steps:
            row = [st["t_s"], *st["state"], *st["a"], st["cross_track_m"], st["active"], st["solve_ms"],
                   st["feedback_ms"], None if st["solver_ok"] is None else float(st["solver_ok"]), st["seq"],
                   st["state_age_ms"],
                   float(st["failsafe"])]
            lines.append(",".join("nan" if v is None else f"{v:.10g}" for v in row)
                         + f",{st['status'].replace(',', ';')}")
        return {"trajectory": self.trajectory.to_csv(out / "trajectory.csv"),
                "log": atomic_write_text(out / "log.csv", "\n".join(lines) + "\n"),
                "summary": write_json(out / "summary.json", self.summary())}


class Topside:
    """The MPC against a robot: :meth:`run` steers it through ``course`` and returns a :class:`LinkResult`.

    Parameters
    ----------
    params : VesselParams
        The MPC's (and the estimator's) model.
    settings : MPCSettings
        The MPC's settings; its diagnostic ``cost_gap_every`` (a converged NLP solve
        every few steps) is switched off, it has no place in a real-time loop.
    course : Course
    transport : Transport
        The link to the robot.
    clock : Clock
        Simulated time, with the robot's time scale.
    link : LinkSettings
    tracker : Transport, optional
        Position fixes (P messages) from a camera tracker: they replace the positions of the state messages.
    solver : str, optional
    fidelity : {"paper", "coupled"}
    noise : dict, optional
        The sensor noise the EKF assumes ({position_m, heading_deg, yaw_rate_deg_s}),
        used when the robot does not send the whole state.
    t_max_s : float, optional
        Time limit (s), hard. Default: :func:`kbctrl.mpc.mission.default_t_max_s`, extended at
        each replan as in :func:`kbctrl.mpc.mission.run_mission` (:class:`kbctrl.mpc.mission.TimeLimit`);
        the summary's ``t_max_s`` is the limit the run ended with.
    on_step : callable, optional
        Called after every sample with (t, mpc).
    """

    def __init__(self, params: VesselParams, settings: MPCSettings, course: Course, transport: Transport,
                 clock: Clock, link: LinkSettings = LinkSettings(), tracker: Transport | None = None,
                 solver: str | None = None, fidelity: str = "paper", noise: dict | None = None,
                 t_max_s: float | None = None, on_step=None):
        self.params = params
        self.settings = settings.replace(cost_gap_every=0)
        self.course = course
        self.transport = transport
        self.tracker = tracker
        self.clock = clock
        self.link = link
        self.fidelity = fidelity
        self.noise = dict(noise or DEFAULT_NOISE)
        self.t_max_s = t_max_s
        self.on_step = on_step
        self.mpc = PathMPC(params, self.settings, course, solver=solver, fidelity=fidelity)
        self.settings = self.mpc.settings   # its model's horizon (MPCSettings.for_model)
        self.observer: EKFObserver | None = None
        self._sensor = _Measured(self.noise)
        # what has come in
        self.newest: _Received | None = None
        self.fix: Fix | None = None
        self.states: list[_Received] = []
        self._state_ns: set[int] = set()
        self._n_ref: int | None = None
        self._n_abs = 0
        self.fixes: list[Fix] = []
        self.state_ages: list[float] = []
        self.offset_s: float | None = None
        self._first_rx: tuple[float, float] | None = None
        self.last_rx_local: float | None = None
        # what has gone out
        self.seq = 0
        self.sent: dict[int, tuple[float, ...]] = {}
        self.sent_wall: dict[int, float] = {}
        self.acked: set[int] = set()
        self.hb_n = 0
        self.hb_wall: dict[int, float] = {}
        self.hb_echoed = 0
        self.last_tx_local = -math.inf
        self.rtt_wall_s: list[float] = []
        self.counts: dict[str, int] = {"commands_sent": 0, "stop_commands_sent": 0, "heartbeats_sent": 0,
                                       "states_received": 0, "fixes_received": 0, "bad_lines": 0}
        self.robot_errors: dict[str, int] = {}
        self.failsafe: list[dict] = []
        self.in_failsafe = False

    # ---- the link
    def _robot_now(self, local: float) -> float:
        """The robot's time now, as far as the topside can tell (no later than the truth)."""
        assert self.offset_s is not None
        return local + self.offset_s

    def _send(self, data: bytes) -> None:
        self.transport.send(data)
        self.last_tx_local = self.clock.now()

    def _heartbeat(self) -> None:
        self.hb_n = seq_next(self.hb_n)
        self.hb_wall[self.hb_n] = time.time()
        self._send(Heartbeat(self.hb_n).encode())
        self.counts["heartbeats_sent"] += 1

    def _command(self, a, stop: bool = False) -> int:
        self.seq = seq_next(self.seq)
        cmd = quantised(Command(self.seq, float(a[0]), float(a[1]), float(a[2])))
        self.sent[cmd.seq] = cmd.a
        self.sent_wall[cmd.seq] = time.time()
        self._send(cmd.encode())
        self.counts["commands_sent"] += 1
        if stop:
            self.counts["stop_commands_sent"] += 1
        return cmd.seq

    def _stop_input(self) -> np.ndarray:
        return np.array([0.0, self.mpc.a_prev[1], 0.0])

    def _poll(self, timeout_wall_s: float) -> None:
        ready = wait_readable([t for t in (self.transport, self.tracker) if t is not None], timeout_wall_s)
        if not ready:
            return
        local = self.clock.now()
        for src in ready:
            for line, wall in src.read_stamped():
                try:
                    msg = decode(line)
                except ProtocolError:
                    self.counts["bad_lines"] += 1
                    continue
                self._take(msg, src is self.tracker, wall, local)

    def _take(self, msg, from_tracker: bool, wall: float, local: float) -> None:
        if from_tracker:
            if isinstance(msg, Fix):
                self.counts["fixes_received"] += 1
                if self.fix is None or msg.t_s > self.fix.t_s:
                    self.fix = msg
                    self.fixes.append(msg)
            return
        self.last_rx_local = local
        if isinstance(msg, State):
            self.counts["states_received"] += 1
            self._count_state(msg.n)
            off = msg.t_s - local
            self.offset_s = off if self.offset_s is None else max(self.offset_s, off)
            if msg.ack is not None:
                self.acked.add(msg.ack)
            if self._first_rx is None:
                self._first_rx = (local, msg.t_s)
            if self.newest is None or msg.t_s > self.newest.msg.t_s:
                psi = msg.psi_rad if self.newest is None else self.newest.psi + ssa(msg.psi_rad - self.newest.psi)
                self.newest = _Received(msg, local, psi)
                self.states.append(self.newest)
        elif isinstance(msg, Ack):
            self.acked.add(msg.seq)
            t0 = self.sent_wall.pop(msg.seq, None)
            if t0 is not None:
                self.rtt_wall_s.append(wall - t0)
        elif isinstance(msg, Heartbeat):
            t0 = self.hb_wall.pop(msg.n, None)
            if t0 is not None:
                self.hb_echoed += 1
                self.rtt_wall_s.append(wall - t0)
        elif isinstance(msg, Error):
            self.robot_errors[msg.code] = self.robot_errors.get(msg.code, 0) + 1

    def _await_ack(self, seq: int, wall_s: float) -> None:
        """Receive until command ``seq`` is acknowledged, at most ``wall_s`` wall-clock seconds.

        The next QP's preparation can wait that long (a quarter of the sample at most); on a
        busy machine the wait leaves the processor to the robot's answer (measured on two
        loaded cores at time scale 20: round trip p99 2.2-2.7 ms with a 2 ms wait, 0.7-1.0 ms
        with 5 ms, 4-5 ms preparing at once).
        """
        w_end = time.monotonic() + wall_s
        while seq not in self.acked:
            left = w_end - time.monotonic()
            if left <= 0:
                return
            self._poll(left)

    def _count_state(self, n: int) -> None:
        """Number the state messages without wrapping (they may overtake each other), for the lost count."""
        if self._n_ref is None:
            self._n_ref, self._n_abs = n, 0
        d = (n - self._n_ref) % SEQ_MOD
        if d >= SEQ_MOD // 2:       # an older message, overtaken on the way
            d -= SEQ_MOD
        self._state_ns.add(self._n_abs + d)
        if d > 0:
            self._n_ref, self._n_abs = n, self._n_abs + d

    # ---- the run
    def connect(self) -> _Received:
        """Heartbeats until the robot's first state message (a UserError after ``connect_wall_s``)."""
        w0 = time.monotonic()
        while self.newest is None or (self.tracker is not None and self.fix is None):
            if time.monotonic() - w0 > self.link.connect_wall_s:
                if self.newest is None:
                    raise UserError(f"--robot {self.transport.url}: no state message from the robot within "
                                    f"{self.link.connect_wall_s:g} s (wall clock)")
                assert self.tracker is not None
                raise UserError(f"--tracker {self.tracker.url}: no position fix within "
                                f"{self.link.connect_wall_s:g} s (wall clock)")
            self._heartbeat()
            self._poll(min(0.05, self.clock.wall_s(self.link.heartbeat_s)))
        return self.newest

    def _needs_filter(self, rec: _Received) -> bool:
        return not (rec.msg.u_m_s is not None and rec.msg.v_m_s is not None
                    and (self.tracker is not None or rec.msg.x_m is not None))

    def _measured(self, rec: _Received) -> tuple[np.ndarray, np.ndarray]:
        """The state to steer on and the measurement vector (x, y, psi, r) at this sample."""
        m = rec.msg
        x, y = (self.fix.x_m, self.fix.y_m) if self.tracker is not None and self.fix is not None else (m.x_m, m.y_m)
        xy = (math.nan if x is None else x, math.nan if y is None else y)
        s = np.array([xy[0], xy[1], rec.psi, m.u_m_s or 0.0, m.v_m_s or 0.0, m.r_rad_s])
        return s, np.array([xy[0], xy[1], rec.psi, m.r_rad_s])

    def _ready(self, t_due: float) -> bool:
        if self.newest is None or self.newest.msg.t_s < t_due - 1e-6:
            return False
        return self.tracker is None or (self.fix is not None and self.fix.t_s >= t_due - 1e-6)

    def _enter_failsafe(self, t: float, reason: str) -> None:
        if not self.in_failsafe:
            self.failsafe.append({"t_s": t, "reason": reason})
            self.in_failsafe = True

    def run(self) -> LinkResult:
        first = self.connect()
        st = self.settings
        dt = st.dt_s
        t0 = first.msg.t_s
        s0, _ = self._measured(first)
        mpc = self.mpc
        estimator = "ekf" if self._needs_filter(first) else "truth"
        if estimator == "ekf":
            self.observer = EKFObserver(self.params, dt, self._sensor, estimate_current=False,
                                        fidelity=self.fidelity)
            # the first plan's circles (and how far off their centres it passes) with the first fix's margin
            mpc.progress.margin_m = st.waypoint_margin_sigma * self.observer.position_sigma_m
        planned = mpc.planned_time_s(s0)
        # The first plan and the first QP before the mission's clock starts (at time scale 20 the
        # planning's wall time is seconds of the robot's): the robot holds its stop at the start
        # meanwhile; the mission then starts at the newest state message.
        mpc.prepare_at(0.0, s0)
        self._poll(0.0)
        assert self.newest is not None
        first = self.newest
        t0 = first.msg.t_s
        s0, _ = self._measured(first)
        limit = TimeLimit(self.t_max_s, self.course, st, planned, mpc.plan_events)
        steps: list[dict] = []
        k = 0
        ended = "time limit"
        used_t: float | None = None
        while True:
            t_due = t0 + k * dt
            if t_due - t0 > limit.s + 1e-9:
                break
            # wait for the sample's state, or until it is stale
            while not self._ready(t_due):
                now = self.clock.now()
                if self._robot_now(now) >= t_due + self.link.stale_s:
                    break
                # a heartbeat, unless the sample is so close that its echo would wait for the MPC's step
                quiet = 0.0 <= t_due - self._robot_now(now) < max(0.02, self.clock.sim_s(0.002))
                if now - self.last_tx_local >= self.link.heartbeat_s and not quiet:
                    self._heartbeat()
                nxt = t_due + self.link.stale_s - (self.offset_s or 0.0)
                if not quiet:
                    nxt = min(nxt, self.last_tx_local + self.link.heartbeat_s)
                self._poll(self.clock.wall_s(max(0.0, nxt - now)))
            now = self.clock.now()
            rec = self.newest
            assert rec is not None
            t = t_due - t0
            fresh = self._ready(t_due) and (used_t is None or rec.msg.t_s > used_t)
            step = {"t_s": t, "state": [None] * NX, "a": [None] * 3, "cross_track_m": None, "active": mpc.active,
                    "solve_ms": None, "feedback_ms": None, "preparation_ms": None, "solver_ok": None, "seq": None,
                    "state_age_ms": None, "failsafe": False, "status": ""}
            if fresh:
                used_t = rec.msg.t_s
                age = self._robot_now(now) - rec.msg.t_s
                self.state_ages.append(age)
                s_meas, y = self._measured(rec)
                t_state = rec.msg.t_s - t0
                if self.observer is not None:
                    self._sensor.y = y
                    s_hat, _ = self.observer.estimate(t_state, np.r_[y[:3], 0.0, 0.0, y[3]], np.zeros(2))
                    mpc.progress.margin_m = st.waypoint_margin_sigma * self.observer.position_sigma_m
                    s_used = s_hat
                else:
                    s_used = s_meas
                failures = mpc.failures
                try:
                    a = np.asarray(mpc.feedback(t_state, s_used), dtype=float)   # prepared at the last sample
                    error = None
                except Exception as exc:   # a failed step must stop the fin, whatever the cause
                    a, error = self._stop_input(), f"MPC step raised {type(exc).__name__}: {exc}"
                log = mpc.logs[-1] if mpc.logs and error is None else None
                step.update(state=list(s_used), state_age_ms=1e3 * age,
                            feedback_ms=None if log is None else 1e3 * log.feedback_s,
                            solver_ok=None if log is None else bool(log.ok),
                            status="" if log is None else log.status,
                            cross_track_m=float(self.course.cross_track_m(min(mpc.active, self.course.n - 1),
                                                                          s_used[:2])[0]),
                            active=mpc.active)
                if mpc.finished and error is None:
                    ended = "finished"
                    steps.append(step)
                    break
                if error is not None or mpc.failures > failures or not np.all(np.isfinite(a)):
                    reason = error or f"unsolvable step (solver: {step['status'] or 'non-finite input'})"
                    self._enter_failsafe(t, reason)
                    a = self._stop_input()
                    mpc.a_prev = a.copy()
                    seq = self._command(a, stop=True)
                    step.update(seq=seq, a=list(a), failsafe=True, status=reason)
                    if error is not None:
                        ended = "MPC error"
                        steps.append(step)
                        break
                else:
                    if self.observer is not None:
                        self.observer.applied(a)
                    self.in_failsafe = False
                    seq = self._command(a)
                    step.update(seq=seq, a=list(a))
                # the command is out: give the robot the processor to acknowledge it, then prepare the next QP
                self._await_ack(seq, min(0.005, 0.25 * self.clock.wall_s(dt)))
                try:
                    mpc.prepare()
                except Exception as exc:   # as above: whatever the cause, the fin stops
                    reason = f"MPC preparation raised {type(exc).__name__}: {exc}"
                    self._enter_failsafe(t, reason)
                    a = self._stop_input()
                    step["seq"] = self._command(a, stop=True)
                    step.update(a=list(a), failsafe=True, status=reason)
                    ended = "MPC error"
                    steps.append(step)
                    break
                if log is not None:
                    step["solve_ms"] = 1e3 * log.solve_s     # feedback and preparation
                    step["preparation_ms"] = 1e3 * log.preparation_s
            else:
                lost = self.last_rx_local is None or now - self.last_rx_local >= self.link.link_timeout_s
                reason = "lost link" if lost else \
                    f"stale sensor data (newest state {self._robot_now(now) - rec.msg.t_s:.2f} s old)"
                self._enter_failsafe(t, reason)
                a = self._stop_input()
                mpc.a_prev = a.copy()
                if self.observer is not None:
                    self.observer.applied(a)
                step["seq"] = self._command(a, stop=True)
                step.update(a=list(a), failsafe=True, status=reason)
                if lost and self.last_rx_local is not None and now - self.last_rx_local >= self.link.abort_s:
                    ended = "lost link"
                    steps.append(step)
                    break
            steps.append(step)
            limit.extend(mpc.plan_events)   # a replan extends the default limit, as in run_mission
            if self.on_step is not None:
                self.on_step(t + dt, mpc)
            # the next sample; when late, the next one still ahead on the robot's clock
            k = max(k + 1, int(math.floor((self._robot_now(self.clock.now()) - t0) / dt + 1e-9)))
        # the final stop, and its acknowledgement
        final = self._command(self._stop_input(), stop=True)
        w_end = self.clock.now() + self.link.link_timeout_s
        while final not in self.acked and self.clock.now() < w_end:
            self._poll(self.clock.wall_s(0.02))
        return self._result(t0, limit.s, ended, steps, estimator, planned)

    def _result(self, t0: float, t_max: float, ended: str, steps: list[dict], estimator: str,
                planned: float | None) -> LinkResult:
        recs = [r for r in self.states if r.msg.t_s >= t0 - 1e-9]
        t = np.array([r.msg.t_s - t0 for r in recs])
        states = np.zeros((len(recs), NX))
        inputs = np.zeros((len(recs), 3))
        uv = np.zeros(2)
        for i, r in enumerate(recs):
            m = r.msg
            if m.u_m_s is not None and m.v_m_s is not None:
                uv = np.array([m.u_m_s, m.v_m_s])
            states[i] = [m.x_m if m.x_m is not None else np.nan, m.y_m if m.y_m is not None else np.nan,
                         r.psi, uv[0], uv[1], m.r_rad_s]
            if m.mode == "R" and m.ack is not None and m.ack in self.sent:
                inputs[i] = self.sent[m.ack]
            elif m.mode == "F" and i > 0:
                inputs[i] = [0.0, inputs[i - 1, 1], 0.0]
        if self.tracker is not None and self.fixes:
            # the camera's positions, interpolated to the state messages' times
            tf = np.array([f.t_s for f in self.fixes])
            states[:, 0] = np.interp(t + t0, tf, [f.x_m for f in self.fixes])
            states[:, 1] = np.interp(t + t0, tf, [f.y_m for f in self.fixes])
        if self.observer is not None:
            # the body velocities the robot does not send: the EKF's, held from one sample to the next
            est = [(st["t_s"], st["state"][3:5]) for st in steps if st["state"][0] is not None]
            if est:
                t_est = np.array([e[0] for e in est])
                idx = np.searchsorted(t_est, t + 1e-9, side="right") - 1
                for i, r in enumerate(recs):
                    if r.msg.u_m_s is None or r.msg.v_m_s is None:
                        states[i, 3:5] = est[idx[i]][1] if idx[i] >= 0 else 0.0
        good = np.all(np.isfinite(states), axis=1)
        t, states, inputs = t[good], states[good], inputs[good]
        plant = Simulator(self.params, self.fidelity)
        trajectory = plant.result(t, states, inputs) if len(t) else plant.result(
            np.zeros(1), np.zeros((1, NX)), np.zeros((1, 3)))
        judge = WaypointProgress(self.course.waypoints_m, self.course.radii_m, self.settings.waypoint_rule,
                                 gate_directions=self.mpc.progress.gate_directions.copy()
                                 if self.mpc.progress.gate_directions is not None else None,
                                 start_m=np.asarray(self.course.start_xy_m))
        if len(t):
            judge.update(0.0, states[0, :2], 0.0, states[0, :2])
            judge.update_path(t, states[:, :2])
        # Noisy positions would count a waypoint on a spike: then the controller's view (on the EKF's estimate,
        # with its margin) is the judge; the simulated robot's --out trajectory has the truth.
        reached = list(self.mpc.reached_at_s) if self.observer is not None else list(judge.reached_at_s)
        finished = self.mpc.finished if self.observer is not None else judge.finished
        expected = (max(self._state_ns) - min(self._state_ns) + 1) if self._state_ns else 0
        lost = {"states": expected - len(self._state_ns),
                "commands_unacknowledged": sum(1 for s in self.sent if s not in self.acked),
                "heartbeats_unanswered": self.counts["heartbeats_sent"] - self.hb_echoed}
        duration = float(t[-1]) if len(t) else 0.0
        rate = None
        if self._first_rx is not None and self.newest is not None and self.newest.t_local > self._first_rx[0] + 1.0:
            rate = (self.newest.msg.t_s - self._first_rx[1]) / (self.newest.t_local - self._first_rx[0])
        return LinkResult(
            course=self.course, settings=self.settings, params=self.params, solver=self.mpc.solver.name,
            fidelity=self.fidelity, robot_url=self.transport.url,
            tracker_url=None if self.tracker is None else self.tracker.url, time_scale=self.clock.time_scale,
            estimator=estimator, t_max_s=t_max, ended=ended, steps=steps, trajectory=trajectory,
            reached_at_s=reached, finished=finished,
            controller_reached_at_s=list(self.mpc.reached_at_s), rtt_wall_s=list(self.rtt_wall_s),
            messages_lost=lost, failsafe=list(self.failsafe),
            counts={**self.counts, "robot_errors": dict(self.robot_errors)}, planned_time_s=planned,
            bytes_up=self.transport.bytes_received, bytes_down=self.transport.bytes_sent, duration_s=duration,
            state_ages_s=list(self.state_ages), robot_t0_s=t0, clock_rate=rate,
            qp_hot_start=self.mpc.qp_hot_start, qp_blasfeo=self.mpc.qp_blasfeo,
            start_preparation_s=self.mpc.start_preparation_s,
            plan_events=list(self.mpc.plan_events),
            missed_approaches=getattr(self.mpc.guidance, "missed_approaches", 0),
            aborted_approaches=getattr(self.mpc.guidance, "aborted_approaches", 0),
            kept_plans=getattr(self.mpc.guidance, "kept_plans", 0))
