"""The simulated Knifebot behind the line protocol: the plant integrated in scaled wall-clock time.

The robot integrates the vessel (:class:`kbctrl.sim.Simulator`, RK4 at 0.01 s) in step
with its :class:`kbctrl.comms.Clock`: simulated time is K times the wall-clock time, and
the plant is never ahead of it. It holds the last command it received (a command takes
effect at the first integration step after it arrives, and is acknowledged at once),
sends its state every ``state_period_s``, echoes heartbeats, and runs its own failsafe:
once armed by a first command, it stops (f = 0, fin straight) when nothing has come
from the topside for ``link_timeout_s`` or no new command for ``command_timeout_s``, and
resumes with the next new command.

Its radio can be made worse: every message in either direction is delayed by
``latency_s`` plus a uniform jitter up to ``jitter_s`` (so lines may overtake each
other) and lost with probability ``loss``. With a :class:`kbctrl.sim.Sensor` the state
messages carry what a real robot measures, noisy: position, heading and yaw rate, not the
body velocities.
"""
from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np

from kbctrl.comms.clock import Clock
from kbctrl.comms.protocol import (
    Ack,
    Command,
    Error,
    Fix,
    Heartbeat,
    ProtocolError,
    State,
    decode,
    finite,
    seq_newer,
)
from kbctrl.comms.transport import Transport, wait_readable
from kbctrl.model.geometry import ssa
from kbctrl.model.params import VesselParams
from kbctrl.sim.disturbance import Sensor
from kbctrl.sim.simulator import SimResult, Simulator

DT_S = 0.01


@dataclass(frozen=True)
class RobotSettings:
    """The robot's timing, failsafe and radio (all times simulated seconds).

    Attributes
    ----------
    state_period_s : float
        A state message every this long (0.1 s: four per MPC sample of 0.4 s).
    link_timeout_s : float
        Failsafe: stop when nothing at all (command or heartbeat) has arrived for this long.
    command_timeout_s : float
        Failsafe: stop when no new command has arrived for this long (the topside's
        heartbeats alone do not keep the fin going).
    latency_s, jitter_s : float
        Each message, in and out, is delayed by latency_s + U(0, jitter_s).
    loss : float
        Each message, in and out, is lost with this probability.
    seed : int
        The radio's and the sensors' random numbers.
    t_end_s : float or None
        Stop the simulation at this time (None: run until stopped).
    """

    state_period_s: float = 0.1
    link_timeout_s: float = 0.5
    command_timeout_s: float = 1.5
    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    seed: int = 0
    t_end_s: float | None = None


@dataclass
class FailsafeEvent:
    t_s: float
    reason: str
    after_s: float
    """Time since the last message (lost link) or the last new command (command timeout)."""


@dataclass
class RobotReport:
    """What the robot saw and did: the counts its summary reports."""

    commands_received: int = 0
    commands_applied: int = 0
    commands_stale: int = 0
    commands_rejected: int = 0
    heartbeats_received: int = 0
    bad_lines: int = 0
    states_sent: int = 0
    lost_in: int = 0
    lost_out: int = 0
    idle_timeouts: int = 0
    """Timeouts while the held command was already the stop (the topside's last word): not counted as stops."""
    failsafe_events: list[FailsafeEvent] = field(default_factory=list)


class SimRobot:
    """The plant, its clock and its link: :meth:`run` until ``t_end_s`` or :meth:`stop`.

    Parameters
    ----------
    params : VesselParams
        The plant's parameters.
    transport : Transport
        The link to the topside (listening).
    clock : Clock
        Simulated time; its time scale must be the topside's.
    start : (x, y, psi)
        The start pose (m, m, rad), at rest.
    settings : RobotSettings
    fidelity : {"paper", "coupled"}
    sensor : Sensor, optional
        Noisy measurements instead of the true state (then no body velocities are sent).
    tracker : Transport, optional
        Where to send position fixes, as a camera tracker would; the state messages then carry no position.
    record : bool
        Keep the true trajectory (every 0.01 s) for :meth:`trajectory`.
    on_first_command : callable, optional
        Called with the robot time when the first command takes effect.
    """

    def __init__(self, params: VesselParams, transport: Transport, clock: Clock, start=(0.0, 0.0, 0.0),
                 settings: RobotSettings = RobotSettings(), fidelity: str = "paper", sensor: Sensor | None = None,
                 tracker: Transport | None = None, record: bool = False,
                 on_first_command: Callable[[float], None] | None = None):
        self.params = params
        self.transport = transport
        self.tracker = tracker
        self.clock = clock
        self.settings = settings
        self.sensor = sensor
        self.plant = Simulator(params, fidelity, dt_s=DT_S)
        self.s = np.array([start[0], start[1], start[2], 0.0, 0.0, 0.0], dtype=float)
        self.a = np.array([0.0, 0.0, 0.0])
        self.k = 0
        self.mode = "I"
        self.ack: int | None = None
        self.report = RobotReport()
        self.rng = np.random.default_rng(settings.seed)
        self.last_rx_s: float | None = None
        self.last_cmd_s: float | None = None
        self._state_every = max(1, int(round(settings.state_period_s / DT_S)))
        self._next_state_k = 0
        self._n_state = 0
        self._inq: list[tuple[float, int, bytes]] = []
        self._outq: list[tuple[float, int, bytes, Transport]] = []
        self._pending: list[tuple[int, int, Command]] = []
        self._counter = 0
        self._arrived_wall: dict[int, float] = {}
        self._reply_to: float | None = None
        self.turnaround_s: list[float] = []
        """Wall-clock seconds from a command's arrival to its acknowledgement (without simulated delays)."""
        self._stopping = False
        self.record = record
        self.on_first_command = on_first_command
        self._states: list[np.ndarray] = [self.s[None, :].copy()]
        self._inputs: list[np.ndarray] = []

    # ---- time
    @property
    def t_s(self) -> float:
        return self.k * DT_S

    def stop(self) -> None:
        """End :meth:`run` at its next turn (e.g. from a signal handler)."""
        self._stopping = True

    # ---- the radio
    def _delay(self) -> float:
        st = self.settings
        return st.latency_s + (st.jitter_s * float(self.rng.random()) if st.jitter_s > 0 else 0.0)

    def _lost(self) -> bool:
        return self.settings.loss > 0 and float(self.rng.random()) < self.settings.loss

    def _send(self, data: bytes, to: Transport | None = None) -> None:
        if self._lost():
            self.report.lost_out += 1
            return
        delay = self._delay()
        if delay <= 0:
            (to or self.transport).send(data)
            return
        self._counter += 1
        heapq.heappush(self._outq, (self.clock.now() + delay, self._counter, data, to or self.transport))

    def _receive(self, now: float) -> None:
        wall = time.time()
        for line, stamp in self.transport.read_stamped():
            if self._lost():
                self.report.lost_in += 1
                continue
            # arrived when the kernel took it (UDP on Linux), not when this loop got round to it
            arrived = now - self.clock.sim_s(max(0.0, wall - stamp))
            self._counter += 1
            heapq.heappush(self._inq, (arrived + self._delay(), self._counter, line))
            self._arrived_wall[self._counter] = stamp

    def _flush(self, now: float) -> None:
        while self._outq and self._outq[0][0] <= now:
            _, _, data, to = heapq.heappop(self._outq)
            to.send(data)

    # ---- messages
    def _deliver(self, now: float) -> None:
        while self._inq and self._inq[0][0] <= now:
            t_rx, counter, line = heapq.heappop(self._inq)
            self._reply_to = self._arrived_wall.pop(counter, None)
            try:
                msg = decode(line)
            except ProtocolError as exc:
                self.report.bad_lines += 1
                self._send(Error(None, exc.code).encode())
                continue
            if isinstance(msg, Heartbeat):
                self.report.heartbeats_received += 1
                self.last_rx_s = t_rx
                self._send(msg.encode())
            elif isinstance(msg, Command):
                self.report.commands_received += 1
                self.last_rx_s = t_rx
                newest = self._pending[-1][2].seq if self._pending else self.ack
                if not seq_newer(msg.seq, newest):
                    self.report.commands_stale += 1
                    self._send(Error(msg.seq, "STALE").encode())
                    continue
                if not self._valid(msg):
                    self.report.commands_rejected += 1
                    self._send(Error(msg.seq, "RANGE").encode())
                    continue
                self.last_cmd_s = t_rx
                step = max(self.k, int(math.ceil(t_rx / DT_S - 1e-9)))
                self._pending.append((step, msg.seq, msg))
                self._send(Ack(msg.seq, step * DT_S).encode())
                if self._reply_to is not None and self.settings.latency_s == 0 and self.settings.jitter_s == 0:
                    self.turnaround_s.append(time.time() - self._reply_to)
            else:
                self.report.bad_lines += 1   # a robot-bound line of a type it does not take
                self._send(Error(None, "FMT").encode())

    def _valid(self, c: Command) -> bool:
        p = self.params
        return (finite(c.f_hz, c.x_br_m, c.alpha_rad) and abs(c.f_hz) <= p.f_max_hz + 1e-9
                and -1e-12 <= c.x_br_m <= p.l_fin_m + 1e-12 and abs(c.alpha_rad) < math.pi / 2)

    def _state_message(self) -> None:
        s = self.s
        if self.sensor is not None:
            y = self.sensor.measure(s)
            x_m, y_m, psi, r = float(y[0]), float(y[1]), float(y[2]), float(y[3])
            u = v = None
        else:
            x_m, y_m, psi, r = float(s[0]), float(s[1]), ssa(float(s[2])), float(s[5])
            u, v = float(s[3]), float(s[4])
        if self.tracker is not None:
            self._send(Fix(self.t_s, x_m, y_m).encode(), self.tracker)
            x_pos: float | None = None
            y_pos: float | None = None
        else:
            x_pos, y_pos = x_m, y_m
        self._send(State(self._n_state, self.t_s, self.ack, self.mode, x_pos, y_pos, psi, u, v, r).encode())
        self._n_state = (self._n_state + 1) % 65536
        self.report.states_sent += 1

    # ---- the failsafe
    def _deadline(self) -> tuple[float, str] | None:
        """When the failsafe stops the robot, and why, if nothing more arrives (None: not armed)."""
        if self.mode != "R" or self.last_rx_s is None or self.last_cmd_s is None:
            return None
        st = self.settings
        a = (self.last_rx_s + st.link_timeout_s, "lost link")
        b = (self.last_cmd_s + st.command_timeout_s, "command timeout")
        return min(a, b)

    def _failsafe(self, reason: str) -> None:
        assert self.last_rx_s is not None and self.last_cmd_s is not None
        since = self.last_rx_s if reason == "lost link" else self.last_cmd_s
        if self.a[0] == 0.0 and self.a[2] == 0.0:
            self.report.idle_timeouts += 1     # already holding the stop: nothing to stop
        else:
            self.report.failsafe_events.append(FailsafeEvent(self.t_s, reason, self.t_s - since))
        self.a = np.array([0.0, self.a[1], 0.0])
        self.mode = "F"

    # ---- the plant
    def _integrate(self, n: int) -> None:
        traj = self.plant.advance(self.s, self.a, n)
        self.s = traj[-1].copy()
        if self.record:
            self._states.append(traj)
            self._inputs.append(np.broadcast_to(self.a, (n, 3)).copy())
        self.k += n

    def _advance_to(self, target_k: int) -> None:
        """Integrate to step ``target_k``, applying commands, the failsafe and the state messages on the way."""
        while True:
            while self._pending and self._pending[0][0] <= self.k:
                _, seq, cmd = self._pending.pop(0)
                self.a = np.array(cmd.a, dtype=float)
                if self.ack is None and self.on_first_command is not None:
                    self.on_first_command(self.t_s)
                self.ack = seq
                self.mode = "R"
                self.report.commands_applied += 1
            dl = self._deadline()
            if dl is not None and dl[0] <= self.t_s + 1e-9:
                self._failsafe(dl[1])
                dl = None
            if self.k >= self._next_state_k:
                self._state_message()
                self._next_state_k = self.k + self._state_every
            if self.k >= target_k:
                return
            stops = [target_k, self._next_state_k]
            if self._pending:
                stops.append(self._pending[0][0])
            if dl is not None:
                stops.append(int(math.ceil(dl[0] / DT_S - 1e-9)))
            n = max(1, min(stops) - self.k)
            self._integrate(n)

    def run(self) -> dict:
        """Run until ``t_end_s`` or :meth:`stop`; the summary."""
        t_end = self.settings.t_end_s
        while not self._stopping:
            now = self.clock.now()
            if t_end is not None and now >= t_end:
                now = t_end
            self._receive(now)
            self._deliver(now)
            self._advance_to(int(math.floor(now / DT_S + 1e-9)))
            self._flush(self.clock.now())
            if t_end is not None and self.t_s >= t_end - 1e-9:
                break
            wake = [(self._next_state_k) * DT_S]
            if self._inq:
                wake.append(self._inq[0][0])
            if self._outq:
                wake.append(self._outq[0][0])
            if self._pending:
                wake.append(self._pending[0][0] * DT_S)
            dl = self._deadline()
            if dl is not None:
                wake.append(dl[0])
            timeout = min(self.clock.wall_s(min(wake) - self.clock.now()), 0.05)
            wait_readable([self.transport], timeout)
        return self.summary()

    def summary(self) -> dict:
        r = self.report
        events = r.failsafe_events
        st = self.settings
        return {
            "t_end_s": self.t_s,
            "time_scale": self.clock.time_scale,
            "listen": self.transport.url,
            "fidelity": self.plant.model.fidelity,
            "commands_received": r.commands_received,
            "commands_applied": r.commands_applied,
            "commands_stale": r.commands_stale,
            "commands_rejected": r.commands_rejected,
            "heartbeats_received": r.heartbeats_received,
            "bad_lines": r.bad_lines,
            "states_sent": r.states_sent,
            "messages_lost_in": r.lost_in,
            "messages_lost_out": r.lost_out,
            "turnaround_ms": None if not self.turnaround_s else {
                "median": 1e3 * float(np.median(self.turnaround_s)),
                "p99": 1e3 * float(np.percentile(self.turnaround_s, 99)),
                "max": 1e3 * float(np.max(self.turnaround_s))},
            "failsafe_stops": len(events),
            "time_to_failsafe_s": events[-1].after_s if events else None,
            "failsafe_events": [asdict(e) for e in events],
            "idle_timeouts": r.idle_timeouts,
            "last_command_seq": self.ack,
            "mode": self.mode,
            "final": {"x_m": float(self.s[0]), "y_m": float(self.s[1]), "psi_rad": float(self.s[2]),
                      "u_m_s": float(self.s[3]), "v_m_s": float(self.s[4]), "r_rad_s": float(self.s[5])},
            "settings": asdict(st),
            "sensor_noise": None if self.sensor is None else {
                "position_m": self.sensor.position_m, "heading_deg": self.sensor.heading_deg,
                "yaw_rate_deg_s": self.sensor.yaw_rate_deg_s},
            "tracker": None if self.tracker is None else self.tracker.url,
        }

    def trajectory(self) -> SimResult:
        """The true path every 0.01 s (needs ``record``), in the simulator's result."""
        states = np.vstack(self._states)
        inputs = np.vstack(self._inputs + [self.a[None, :]]) if self._inputs else self.a[None, :].copy()
        return self.plant.result(np.arange(len(states)) * DT_S, states, inputs)
