"""The topside link and the simulated robot: the protocol, the robot's failsafe, courses over UDP and serial.

The robot runs as a real process (``python -m kbctrl.robot``) at time scale 20-40, so a
40 s course takes about two seconds; the topside runs in-process through its CLI's main,
except where it is to be killed.
"""
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from kbctrl.comms import protocol as P
from kbctrl.comms.clock import Clock
from kbctrl.comms.transport import Endpoint, UdpTransport, open_transport, parse_endpoint
from kbctrl.errors import UserError, run_cli
from kbctrl.identify.logs import load_log
from kbctrl.link import cli as link_cli
from kbctrl.link.topside import Topside
from kbctrl.mpc.course import Course, load_course
from kbctrl.mpc.mission import default_t_max_s, replanned_t_max_s, run_mission
from kbctrl.mpc.nmpc import load_mpc_settings
from kbctrl.robot import cli as robot_cli
from kbctrl.robot.robot import RobotSettings, SimRobot
from kbctrl.sim.simulator import Schedule, Simulator

from conftest import REPO

WAYPOINTS = [(3.0, 0.0), (5.0, 2.0)]


@pytest.fixture(scope="module")
def course_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("course") / "short.yaml"
    path.write_text(yaml.safe_dump({"name": "short", "start": {"x": 0.0, "y": 0.0, "psi_deg": 0.0},
                                    "acceptance_radius": 0.5, "waypoints": [list(w) for w in WAYPOINTS]}))
    return path


@pytest.fixture(scope="module")
def in_process(params):
    return run_mission(params, Course.from_waypoints(WAYPOINTS, acceptance_radius_m=0.5, name="short")).summary()


class Robot:
    """``python -m kbctrl.robot`` in a subprocess; ``url`` is the address it printed."""

    def __init__(self, tmp_path: Path, *args: str, listen: str = "udp://127.0.0.1:0", scale: float = 20):
        self.json = tmp_path / "robot.json"
        self.proc = subprocess.Popen([sys.executable, "-m", "kbctrl.robot", "--listen", listen, "--time-scale",
                                      str(scale), "--json", str(self.json), "--t-end", "2000", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        self.url = self.line().removeprefix("listening on ")

    def line(self, timeout_s: float = 60.0) -> str:
        out: list[str] = []
        reader = threading.Thread(target=lambda: out.append(self.proc.stdout.readline()), daemon=True)
        reader.start()
        reader.join(timeout_s)
        assert out and out[0], f"the robot printed nothing: {self.proc.stderr.read() if self.proc.poll() else ''}"
        return out[0].strip()

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        _, err = self.proc.communicate(timeout=30)
        assert self.proc.returncode == 0, err
        return json.loads(self.json.read_text())


@pytest.fixture
def robots():
    started: list[Robot] = []

    def start(*args, **kw) -> Robot:
        r = Robot(*args, **kw)
        started.append(r)
        return r
    yield start
    for r in started:
        if r.proc.poll() is None:
            r.proc.kill()
            r.proc.communicate()


def _link(course_file, url, out, scale, *extra):
    args = ["--waypoints", str(course_file), "--robot", url, "--time-scale", str(scale), "--out", str(out),
            "--quiet", *extra]
    assert link_cli.main(args) == 0
    return json.loads((out / "summary.json").read_text())


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# ---------------------------------------------------------------- the protocol

def test_every_message_survives_the_wire():
    msgs = [P.Command(7, 1.5, 0.04, -0.5236), P.Command(P.SEQ_MOD - 1, -1.0, 0.3, -1.3963),
            P.Heartbeat(0), P.Ack(12, 123.45), P.Error(None, "CHK"), P.Error(9, "STALE"),
            P.State(3, 12.3, 7, "R", 1.234, -0.5, -3.1, 0.1412, -0.0031, 0.0123),
            P.State(4, 12.4, None, "I", None, None, 0.0, None, None, 0.0), P.Fix(1.5, -2.0, 3.25)]
    for m in msgs:
        line = m.encode()
        assert line.endswith(b"\n") and line.isascii() and b"\n" not in line[:-1]
        assert P.decode(line) == m
    worst = P.Command(P.SEQ_MOD - 1, -2.99, 0.2999, -1.5707)
    assert len(worst.encode()) <= 30
    # the wire's resolution: 0.01 Hz, 0.1 mm, 0.1 mrad
    c = P.decode(P.Command(1, 1.23456, 0.0412345, 0.123456).encode())
    assert (c.f_hz, c.x_br_m, c.alpha_rad) == (1.23, 0.0412, 0.1235)
    assert P.seq_newer(0, P.SEQ_MOD - 1) and not P.seq_newer(5, 5) and not P.seq_newer(4, 5)


@pytest.mark.parametrize("line,code", [
    (b"C,7,150,400,-5236*00\n", "CHK"),          # wrong checksum
    (b"C,7,150,400,-5236\n", "CHK"),             # none
    (P.frame("C,7,150,400"), "FMT"),             # a field short
    (P.frame("C,7,1.5,400,0"), "FMT"),           # not fixed point
    (P.frame("C,70000,150,400,0"), "FMT"),       # seq out of range
    (P.frame("X,1"), "FMT"),                     # unknown type
    (P.frame("S,1,100,,Q,0,0,0,0,0,0"), "FMT"),  # unknown mode
])
def test_a_damaged_line_is_rejected(line, code):
    with pytest.raises(P.ProtocolError) as exc:
        P.decode(line)
    assert exc.value.code == code
    good = P.Command(7, 1.5, 0.04, -0.5236).encode()
    flipped = good.replace(b"150", b"151")
    with pytest.raises(P.ProtocolError):
        P.decode(flipped)


def test_urls():
    assert parse_endpoint("udp://127.0.0.1:5000", "--robot") == Endpoint("udp", host="127.0.0.1", port=5000)
    assert parse_endpoint("serial:///dev/ttyUSB0?baud=57600", "--robot").device == "/dev/ttyUSB0"
    assert parse_endpoint("serial:///dev/ttyS1", "--robot").baud == 57600
    assert parse_endpoint("pty", "--listen", ("udp", "pty")).scheme == "pty"
    assert robot_cli.parse_start("1,-2,90") == (1.0, -2.0, math.pi / 2)
    assert robot_cli.parse_args(["--listen", "pty", "--start", "-1,0,45"]).start == "-1,0,45"


def test_serial_needs_pyserial_only_when_opened(monkeypatch):
    monkeypatch.setitem(sys.modules, "serial", None)
    from kbctrl.comms.transport import SerialTransport
    with pytest.raises(UserError, match="pyserial"):
        SerialTransport(parse_endpoint("serial:///dev/ttyUSB0", "--robot"))


# ---------------------------------------------------------------- the robot alone

def test_robot_holds_the_command_and_stops_itself(params):
    """In-process robot at time scale 10; a test socket plays the topside, then goes silent."""
    k = 10.0
    transport = UdpTransport(Endpoint("udp", host="127.0.0.1", port=0), listen=True)
    robot = SimRobot(params, transport, Clock(k), start=(1.0, -2.0, 0.5), settings=RobotSettings(t_end_s=4.0))
    result: dict = {}
    th = threading.Thread(target=lambda: result.update(robot.run()))
    th.start()
    top = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    host, port = transport.sock.getsockname()
    top.settimeout(0.5)
    lines = []
    top.sendto(P.Command(1, 2.0, 0.04, 0.3).encode(), (host, port))
    top.sendto(b"C,2,200,400,3000*00\n", (host, port))           # a bad checksum
    top.sendto(P.Command(1, 2.0, 0.04, 0.3).encode(), (host, port))   # an old seq
    for seq in range(2, 6):                                           # 0.4 s apart, then silence
        time.sleep(0.4 / k)
        top.sendto(P.Command(seq, 2.0, 0.04, 0.3).encode(), (host, port))
    th.join(timeout=30)
    top.setblocking(False)
    try:
        while True:
            lines.append(P.decode(top.recv(256)))
    except BlockingIOError:
        pass
    top.close()
    transport.close()
    assert result["commands_applied"] == 5 and result["commands_stale"] == 1 and result["bad_lines"] == 1
    assert {"STALE", "CHK"} <= {m.code for m in lines if isinstance(m, P.Error)}
    assert {m.seq for m in lines if isinstance(m, P.Ack)} == {1, 2, 3, 4, 5}
    assert result["failsafe_stops"] == 1
    event = result["failsafe_events"][0]
    assert event["reason"] == "lost link"
    assert 0.5 - 1e-6 <= result["time_to_failsafe_s"] <= 0.5 + 0.02
    states = [m for m in lines if isinstance(m, P.State)]
    assert np.allclose([states[0].x_m, states[0].y_m, states[0].psi_rad], [1.0, -2.0, 0.5], atol=0.01)  # --start
    assert states[-1].mode == "F" and states[-1].ack == 5
    moving = [m for m in states if m.mode == "R"]
    assert moving and moving[-1].u_m_s > 0.01                       # it swam while commanded
    assert result["final"]["u_m_s"] < moving[-1].u_m_s               # and slows down after the stop


# ---------------------------------------------------------------- the link against the robot

def test_course_over_udp_ends_as_in_process(course_file, in_process, robots, tmp_path, params):
    # At time scale 10, not the benchmark's 20 (bench_link.py): a sample is 40 ms of wall time, so
    # a shared machine's scheduling delays of a few ms (three busy processes on two cores put this
    # run 7 % late at 20) stay well inside the 5 % the two runs may differ by.
    robot = robots(tmp_path, scale=10)
    s = _link(course_file, robot.url, tmp_path / "run", 10)
    time.sleep(0.2)                              # 2 s simulated after the link's last word
    r = robot.stop()
    assert s["finished"] and s["waypoints_reached"] == in_process["waypoints_reached"] == 2
    assert abs(s["time_s"] / in_process["time_s"] - 1) < 0.05, (s["time_s"], in_process["time_s"])
    assert s["ended"] == "finished" and s["estimator"] == "truth"
    for key in ("median", "p99", "max"):
        assert s["link_latency_ms"][key] > 0
    assert {"messages_lost", "failsafe_stops", "failsafe_reasons"} <= set(s)
    # the MPC's two phases as kbctrl.mpc reports them: the feedback alone is below the whole step
    for key in ("solve_ms", "feedback_ms", "preparation_ms"):
        assert set(s[key]) == {"median", "p95", "p99", "max"} and s[key]["median"] > 0, key
    assert s["feedback_ms"]["median"] < s["solve_ms"]["median"]
    assert s["qp_blasfeo"] == in_process["qp_blasfeo"] and s["qp_blasfeo"].startswith("BLASFEO ")
    assert r["commands_received"] >= s["n_steps"] - 2 and r["mode"] in ("R", "F")
    assert r["last_command_seq"] == s["commands_sent"]   # the final stop was the last command it applied,
    assert r["idle_timeouts"] >= 1                       # so the quiet link after it is no failsafe stop
    # the log: kbctrl.mpc's trajectory.csv columns, read by kbctrl.identify
    header = (tmp_path / "run" / "trajectory.csv").read_text().splitlines()[0]
    sim = Simulator(params).run(np.zeros(6), Schedule.constant((1.0, 0.04, 0.0)), 0.1)
    assert header.split(",") == list(sim.columns())
    log = load_log(tmp_path / "run" / "trajectory.csv", params)
    assert log.n > 100 and np.any(log.inputs[:, 0] > 1.0)


def test_lossy_late_link_still_finishes(course_file, robots, tmp_path):
    robot = robots(tmp_path, "--loss", "0.05", "--latency-ms", "20", "--jitter-ms", "5", scale=25)
    s = _link(course_file, robot.url, tmp_path / "run", 25)
    r = robot.stop()
    assert s["finished"], s["failsafe_reasons"]
    assert s["messages_lost"] > 0 and r["messages_lost_in"] + r["messages_lost_out"] > 0
    assert s["link_latency_ms"]["median"] >= 2 * 20 / 25 * 0.9      # two 20 ms legs, at time scale 25


def test_serial_over_a_pty_pair(course_file, robots, tmp_path):
    pytest.importorskip("serial")
    robot = robots(tmp_path, listen="pty", scale=40)
    assert robot.url.startswith("serial:///dev/")
    s = _link(course_file, robot.url, tmp_path / "run", 40)
    robot.stop()
    assert s["finished"] and s["robot"].startswith("serial://")


def test_tracker_and_noisy_sensors(course_file, robots, tmp_path, params):
    """Positions from a tracker's fixes, noisy heading and rate without velocities: the topside runs the EKF."""
    port = _free_port()
    noise = tmp_path / "noise.yaml"
    noise.write_text("position_m: 0.02\nheading_deg: 0.5\nyaw_rate_deg_s: 0.1\n")
    robot = robots(tmp_path, "--tracker", f"udp://127.0.0.1:{port}", "--noise", str(noise), scale=30)
    s = _link(course_file, robot.url, tmp_path / "run", 30, "--tracker", f"udp://127.0.0.1:{port}",
              "--noise", str(noise))
    robot.stop()
    assert s["estimator"] == "ekf" and s["fixes_received"] > 50
    assert s["waypoints_reached"] >= 1
    log = load_log(tmp_path / "run" / "trajectory.csv", params)
    assert np.all(np.isfinite(log.y)) and log.velocity is not None


def test_killing_the_link_stops_the_robot(course_file, robots, tmp_path):
    robot = robots(tmp_path, scale=20)
    link = subprocess.Popen([sys.executable, "-m", "kbctrl.link", "--waypoints", str(course_file), "--robot",
                             robot.url, "--time-scale", "20", "--out", str(tmp_path / "run"), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=REPO)
    try:
        assert robot.line().startswith("first command at t =")
        time.sleep(0.5)                          # 10 s into the course
        assert link.poll() is None
        link.kill()
        link.wait(timeout=30)
        time.sleep(0.3)                          # 6 s of simulated time for the robot to notice
    finally:
        if link.poll() is None:
            link.kill()
        link.communicate()
    r = robot.stop()
    assert r["failsafe_stops"] >= 1 and r["time_to_failsafe_s"] <= 1.0, r["failsafe_events"]
    assert r["failsafe_events"][-1]["reason"] == "lost link" and r["mode"] == "F"
    assert not (tmp_path / "run").exists()       # a killed run leaves nothing half-written


def test_the_link_stops_the_fin_when_the_robot_goes_quiet(course_file, robots, tmp_path):
    """A robot frozen mid-run (SIGSTOP): the topside's failsafe names the lost link and sends only stops."""
    robot = robots(tmp_path, scale=20)
    done: dict = {}
    th = threading.Thread(target=lambda: done.update(s=_link(course_file, robot.url, tmp_path / "run", 20,
                                                             "--t-max", "30")))
    th.start()
    assert robot.line().startswith("first command at t =")
    time.sleep(0.4)
    os.kill(robot.proc.pid, signal.SIGSTOP)
    time.sleep(0.3)                              # 6 s simulated: stale data, then a lost link
    os.kill(robot.proc.pid, signal.SIGCONT)
    th.join(timeout=60)
    robot.stop()
    s = done["s"]
    reasons = [f["reason"] for f in s["failsafe_reasons"]]
    assert s["failsafe_stops"] >= 1 and any(r.startswith(("stale", "lost link")) for r in reasons), reasons
    rows = [ln.split(",") for ln in (tmp_path / "run" / "log.csv").read_text().splitlines()[1:]]
    stops = [r for r in rows if r[17] == "1"]
    assert stops and all(float(r[7]) == 0.0 and float(r[9]) == 0.0 for r in stops)


def test_an_unsolvable_step_commands_the_stop(course_file, robots, tmp_path, params):
    robot = robots(tmp_path, scale=20)
    transport = open_transport(parse_endpoint(robot.url, "--robot"), listen=False, option="--robot")
    top = Topside(params, load_mpc_settings(params=params), load_course(course_file), transport, Clock(20))
    top.mpc.force_failure_at({10, 11})
    try:
        res = top.run()
    finally:
        transport.close()
    robot.stop()
    s = res.summary()
    # (on a loaded machine a stalled topside may add a stale-data stop of its own: only these are counted here)
    # (the forced failures are the MPC's 11th and 12th steps: at 4.0 and 4.4 s unless a sample was skipped)
    unsolvable = [f for f in s["failsafe_reasons"] if f["reason"].startswith("unsolvable step")]
    stops = [st for st in res.steps if st["failsafe"] and st["status"].startswith("unsolvable")]
    assert len(unsolvable) == 1 and len(stops) == 2, s["failsafe_reasons"]     # one episode, a stop each step
    assert unsolvable[0]["t_s"] == stops[0]["t_s"] and stops[0]["t_s"] >= 4.0 - 1e-9
    assert all(st["a"][0] == 0.0 and st["a"][2] == 0.0 for st in stops)
    after = next(st for st in res.steps if st["t_s"] > stops[1]["t_s"] + 0.1)
    assert not after["failsafe"] and after["a"][0] > 0                         # the MPC steers again
    assert s["finished"]


def test_a_replan_extends_the_default_time_limit_in_the_link_as_in_process(course_file, robots, tmp_path, params):
    # A replan forced from a pose 8 m away (then one from the vessel's own, off that path): the
    # default limit grows with the replans by replanned_t_max_s, over the link as in run_mission.
    def far_replan(t, mpc):
        if len(mpc.plan_events) == 1 and t >= 4.0:
            mpc.guidance.replan(t, np.array([-6.0, -6.0, math.pi]), "forced (test)")

    def expected(events, course, settings):
        first = lim = default_t_max_s(course, settings, events[0]["planned_time_s"])
        for e in events[1:]:
            lim = replanned_t_max_s(lim, first, e["t_s"], e["planned_time_s"])
        return first, lim

    settings, course = load_mpc_settings(params=params), load_course(course_file)
    robot = robots(tmp_path, scale=20)
    transport = open_transport(parse_endpoint(robot.url, "--robot"), listen=False, option="--robot")
    top = Topside(params, settings, course, transport, Clock(20), on_step=far_replan)
    try:
        s = top.run().summary()
    finally:
        transport.close()
    robot.stop()
    local = run_mission(params, course, settings, on_step=far_replan).summary()
    for run in (s, local):
        assert [e["reason"] for e in run["plan_events"][:2]] == ["start", "forced (test)"]
        assert run["replans"] >= 2   # the forced one, then one from the vessel's own pose
        first, lim = expected(run["plan_events"], course, settings)
        assert lim > first and run["t_max_s"] == pytest.approx(lim)
        assert run["finished"] and run["time_s"] < run["t_max_s"]


# ---------------------------------------------------------------- bad input: one line, exit 2

@pytest.fixture(scope="module")
def busy_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    yield s.getsockname()[1]
    s.close()


@pytest.fixture(scope="module")
def bad_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("badlink")
    (d / "a_file").write_text("x\n")
    (d / "noise.yaml").write_text("position_m: 0.1\nheading_deg: 1\n")
    return d


ROBOT_BAD = [
    (["--listen", "tcp://127.0.0.1:5000"], ["--listen", "unknown link"]),
    (["--listen", "udp://127.0.0.1:port"], ["--listen", "0..65535"]),
    (["--listen", "udp://127.0.0.1"], ["--listen", "udp://HOST:PORT"]),
    (["--listen", "udp://192.0.2.1:5000"], ["--listen", "loopback only"]),
    (["--listen", "udp://127.0.0.1:{busy}"], ["--listen", "port in use"]),
    (["--start", "1,2"], ["--start", "x,y,psi_deg"]),
    (["--start", "a,b,c"], ["--start", "x,y,psi_deg"]),
    (["--time-scale", "0"], ["--time-scale", "positive"]),
    (["--time-scale", "-2"], ["--time-scale", "positive"]),
    (["--loss", "1"], ["--loss", "[0, 1)"]),
    (["--loss", "-0.1"], ["--loss", "[0, 1)"]),
    (["--latency-ms", "-5"], ["--latency-ms", ">= 0"]),
    (["--link-timeout-s", "0"], ["--link-timeout-s", "positive"]),
    (["--noise", "{d}/absent.yaml"], ["absent.yaml"]),
    (["--noise", "{d}/noise.yaml"], ["noise.yaml", "yaw_rate_deg_s"]),
    (["--json", "{d}/a_file/x.json"], ["--json", "a_file is a file"]),
    (["--out", "{d}/a_file"], ["--out", "is a file"]),
    (["--fidelity", "exact"], ["--fidelity", "invalid choice"]),
    (["--no-such-flag"], ["unrecognized arguments"]),
]
LINK_BAD = [
    (["--robot", "ftp://robot:21"], ["--robot", "unknown link"]),
    (["--robot", "udp://localhost"], ["--robot", "udp://HOST:PORT"]),
    (["--robot", "udp://127.0.0.1:99999"], ["--robot", "0..65535"]),
    (["--robot", "serial://dev/ttyUSB0"], ["--robot", "three slashes"]),
    (["--robot", "serial:///dev/ttyUSB0?baud=fast"], ["--robot", "baud must be a positive whole number"]),
    (["--robot", "serial:///dev/ttyUSB0?parity=N"], ["--robot", "unknown setting 'parity'"]),
    (["--tracker", "udp://127.0.0.1:{busy}"], ["--tracker", "port in use"]),
    (["--tracker", "serial:///dev/ttyS0"], ["--tracker", "unknown link"]),
    (["--time-scale", "0"], ["--time-scale", "positive"]),
    (["--stale-s", "-1"], ["--stale-s", "positive"]),
    (["--t-max", "0"], ["--t-max", "positive"]),
    (["--noise", "{d}/noise.yaml"], ["noise.yaml", "yaw_rate_deg_s"]),
    (["--waypoints", "{d}/absent.yaml"], ["absent.yaml"]),
    (["--json", "{d}/a_file/x.json"], ["--json", "a_file is a file"]),
    (["--out", "{d}/a_file"], ["--out", "is a file"]),
    (["--solver", "newton"], ["--solver", "invalid choice"]),
]
CASES = [("robot", *row) for row in ROBOT_BAD] + [("link", *row) for row in LINK_BAD]


@pytest.mark.parametrize("cmd,extra,fragments", CASES,
                         ids=lambda x: x if isinstance(x, str) else "-".join(map(str, x))[:40].replace("{d}/", ""))
def test_bad_input_is_one_line_and_exit_2(cmd, extra, fragments, bad_dir, busy_port, tmp_path, capsys, monkeypatch,
                                          course_file):
    monkeypatch.chdir(tmp_path)
    base = {"robot": ["--listen", "udp://127.0.0.1:0", "--t-end", "0.1"],
            "link": ["--waypoints", str(course_file), "--robot", "udp://127.0.0.1:9", "--connect-timeout-s", "0.2"]}
    args = [a.replace("{d}", str(bad_dir)).replace("{busy}", str(busy_port)) for a in base[cmd] + extra]
    main = robot_cli.main if cmd == "robot" else link_cli.main
    with pytest.raises(SystemExit) as exc:
        run_cli(main, args)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert exc.value.code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    assert not (tmp_path / "runs").exists()
    assert not (bad_dir / "a_file").is_dir()


def test_no_robot_is_one_line_and_nothing_written(course_file, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    port = _free_port()          # nobody listens there
    with pytest.raises(SystemExit) as exc:
        run_cli(link_cli.main, ["--waypoints", str(course_file), "--robot", f"udp://127.0.0.1:{port}",
                                "--connect-timeout-s", "0.3", "--time-scale", "20"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "no state message from the robot" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "runs").exists()


def test_kbctrl_lists_link_and_robot():
    from kbctrl.cli import COMMANDS, usage
    assert {"link", "robot"} <= set(COMMANDS) and "link" in usage()
    for main in (link_cli.main, robot_cli.main):
        with pytest.raises(SystemExit) as exc:
            run_cli(main, ["--help"])
        assert exc.value.code == 0
    assert math.isclose(Clock(20).sim_s(0.5), 10.0)
