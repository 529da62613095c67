"""Benchmark: the topside link against the simulated robot, measured on the issue's targets.

``python benchmarks/bench_link.py [--course square] [--time-scale 20]``

Runs the course in-process (``run_mission``), then over the link against
``python -m kbctrl.robot`` at the time scale: over loopback UDP, with 5 % loss and 20 ms
latency (each way, simulated) at the robot, and over a pseudo-terminal pair through
pyserial (if installed). For each: finished, waypoints, time and its ratio to the
in-process run, the round trip (wall-clock ms, median / p99 / max), messages lost and
failsafe stops. Then kills the link process mid-run and reports how long the robot took
to stop itself (simulated s). The targets are printed with each figure, and beside the
round trip the machine's floor at the time: a bare Python UDP echo between two processes
(on a loaded machine the tail of both is the kernel's and the scheduler's, not the link's).
"""
import argparse
import json
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from kbctrl.link import cli as link_cli
from kbctrl.model.params import load_params
from kbctrl.mpc.course import load_course
from kbctrl.mpc.mission import run_mission
from kbctrl.resources import resolve

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--course", default="square")
ap.add_argument("--time-scale", type=float, default=20.0)
args = ap.parse_args()
K = args.time_scale
tmp = Path(tempfile.mkdtemp(prefix="kbctrl-bench-link-"))
course_path = resolve(Path(args.course), "course")


def start_robot(name: str, *extra: str, listen: str = "udp://127.0.0.1:0"):
    proc = subprocess.Popen([sys.executable, "-m", "kbctrl.robot", "--listen", listen, "--time-scale", str(K),
                             "--json", str(tmp / f"{name}-robot.json"), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = proc.stdout.readline().strip().removeprefix("listening on ")
    return proc, url


def stop_robot(proc, name: str) -> dict:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    return json.loads((tmp / f"{name}-robot.json").read_text())


def over_link(name: str, *extra: str, listen: str = "udp://127.0.0.1:0") -> tuple[dict, dict, float]:
    proc, url = start_robot(name, *extra, listen=listen)
    t0 = time.perf_counter()
    link_cli.main(["--waypoints", str(course_path), "--robot", url, "--time-scale", str(K),
                   "--out", str(tmp / name), "--quiet"])
    wall = time.perf_counter() - t0
    return json.loads((tmp / name / "summary.json").read_text()), stop_robot(proc, name), wall


ECHO = '''import socket
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1], flush=True)
while True:
    d, a = s.recvfrom(64)
    if d == b"q": break
    s.sendto(d, a)
'''


def echo_floor(n: int = 500) -> np.ndarray:
    """Round trips (ms) of one byte to a bare Python echo process and back: this machine's floor now."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO], stdout=subprocess.PIPE, text=True)
    port = int(proc.stdout.readline())
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        sock.sendto(b"x", ("127.0.0.1", port))
        select.select([sock], [], [], 1.0)
        sock.recvfrom(64)
        out.append(time.perf_counter() - t0)
        time.sleep(0.005)
    sock.sendto(b"q", ("127.0.0.1", port))
    proc.wait()
    sock.close()
    return 1e3 * np.array(out)


params = load_params()
course = load_course(course_path)
t0 = time.perf_counter()
ref = run_mission(params, course).summary()
print(f"course {course.name}: {course.n} waypoints; in-process run {ref['time_s']:.1f} s simulated "
      f"({time.perf_counter() - t0:.1f} s wall); link runs at time scale {K:g}")
print()
head = (f"{'case':28s} {'done':>5s} {'wps':>5s} {'time s':>7s} {'ratio':>6s} {'rtt med':>8s} {'p99':>6s} "
        f"{'max':>6s} {'lost':>5s} {'stops':>5s} {'wall s':>6s}")
print(head)
print("-" * len(head))
print(f"{'in-process (run_mission)':28s} {str(ref['finished']):>5s} {ref['waypoints_reached']:>2d}/{course.n:<2d} "
      f"{ref['time_s']:7.1f} {1.0:6.3f}")
cases = [("udp", "loopback UDP", ()), ("lossy", "UDP, 5 % loss, 20 ms latency", ("--loss", "0.05", "--latency-ms",
                                                                                 "20"))]
try:
    import serial  # noqa: F401
    cases.append(("pty", "serial over a pty pair", ()))
except ImportError:
    print("(pyserial is not installed: no serial case)")
results, results_robot = {}, {}
for key, label, extra in cases:
    s, r, wall = over_link(key, *extra, listen="pty" if key == "pty" else "udp://127.0.0.1:0")
    results[key], results_robot[key] = s, r
    rtt = s["link_latency_ms"]
    print(f"{label:28s} {str(s['finished']):>5s} {s['waypoints_reached']:>2d}/{course.n:<2d} {s['time_s']:7.1f} "
          f"{s['time_s'] / ref['time_s']:6.3f} {rtt['median']:8.2f} {rtt['p99']:6.2f} {rtt['max']:6.2f} "
          f"{s['messages_lost']:5d} {s['failsafe_stops']:5d} {wall:6.1f}", flush=True)

# kill the link process mid-run: the robot must stop itself
proc, url = start_robot("kill")
link = subprocess.Popen([sys.executable, "-m", "kbctrl.link", "--waypoints", str(course_path), "--robot", url,
                         "--time-scale", str(K), "--out", str(tmp / "kill"), "--quiet"],
                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
first: list[str] = []
reader = threading.Thread(target=lambda: first.append(proc.stdout.readline()), daemon=True)
reader.start()
reader.join(120)
time.sleep(0.3 * ref["time_s"] / K)          # a third of the way round
link.kill()
link.wait()
time.sleep(2.0 / K * 5)                       # 10 s simulated for the robot to notice
killed = stop_robot(proc, "kill")
print()
udp, lossy = results["udp"], results["lossy"]
ratio = udp["time_s"] / ref["time_s"]
same = udp["waypoints_reached"] == ref["waypoints_reached"] and udp["finished"] == ref["finished"]
p99 = udp["link_latency_ms"]["p99"]
ttf = killed["time_to_failsafe_s"]
print("targets:")
print(f"  loopback UDP at time scale {K:g} ends as in-process: same waypoints {same}, time ratio {ratio:.3f} "
      f"(within 5 %: {abs(ratio - 1) <= 0.05})")
floor = echo_floor()
print(f"  round trip p99 {p99:.2f} ms (at most 2 ms: {p99 <= 2.0}); median {udp['link_latency_ms']['median']:.2f} ms; "
      f"the robot's own turnaround p99 {results_robot['udp']['turnaround_ms']['p99']:.2f} ms")
print(f"  (this machine now: a bare Python UDP echo process answers in median {np.median(floor):.2f} ms, "
      f"p99 {np.percentile(floor, 99):.2f} ms, max {floor.max():.2f} ms)")
print(f"  5 % loss and 20 ms latency: finished {lossy['finished']} in {lossy['time_s']:.1f} s, "
      f"{lossy['messages_lost']} messages lost, {lossy['failsafe_stops']} topside failsafe stops")
print(f"  link killed mid-run: robot failsafe stops {killed['failsafe_stops']}, time to failsafe "
      f"{'-' if ttf is None else f'{ttf:.2f}'} s simulated (within 1 s: {ttf is not None and ttf <= 1.0})")
