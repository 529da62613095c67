"""``python -m kbctrl.robot --listen udp://127.0.0.1:PORT``: the simulated Knifebot behind the line protocol.

The plant (the vessel's model, RK4 at 0.01 s) runs in scaled wall-clock time, holds the
last command it received and stops itself when the topside goes silent. ``--listen pty``
makes a pseudo-terminal pair and prints the serial port for the topside. The first line
printed is ``listening on URL``, the next (unless ``--quiet``) ``first command at t = T s``;
the robot runs until ``--t-end`` or until it is stopped (SIGTERM, SIGINT), then prints and
writes its summary (``--json``; ``--out DIR``: also the true path, trajectory.csv).
Times are simulated seconds, K = ``--time-scale`` times the wall clock; the topside must
run at the same K. docs/protocol.md describes the messages.
"""
from __future__ import annotations

import math
import signal
import sys
from pathlib import Path

import numpy as np

from kbctrl.comms.clock import Clock, check_time_scale
from kbctrl.comms.transport import open_transport, parse_endpoint
from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.config import check_keys, number, read_yaml
from kbctrl.model.params import load_params
from kbctrl.options import add_config, add_fidelity, check_writable, positive
from kbctrl.robot.robot import RobotSettings, SimRobot
from kbctrl.sim.disturbance import Sensor

NOISE_KEYS = ("position_m", "heading_deg", "yaw_rate_deg_s")


def _join_start(argv: list[str]) -> list[str]:
    """``--start -1,0,90`` -> ``--start=-1,0,90``: argparse would take "-1,0,90" for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] == "--start" and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            out.append(f"--start={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def parse_args(argv):
    argv = _join_start(list(sys.argv[1:] if argv is None else argv))
    ap = ArgumentParser(prog="python -m kbctrl.robot", description=__doc__.splitlines()[0])
    ap.add_argument("--listen", required=True, metavar="URL",
                    help="udp://127.0.0.1:PORT (loopback only; port 0 picks a free one) or pty")
    add_config(ap)
    add_fidelity(ap, "the plant's model fidelity (default: paper)")
    ap.add_argument("--start", default="0,0,0", metavar="x,y,psi_deg",
                    help="start pose: north, east (m) and heading (deg), at rest; default 0,0,0")
    ap.add_argument("--latency-ms", type=float, default=0.0, metavar="L",
                    help="delay of every message in and out, simulated ms; default 0")
    ap.add_argument("--jitter-ms", type=float, default=0.0, metavar="J",
                    help="plus a uniform random delay up to J simulated ms; default 0")
    ap.add_argument("--loss", type=float, default=0.0, metavar="P",
                    help="probability that a message in or out is lost, in [0, 1); default 0")
    ap.add_argument("--noise", type=Path, metavar="YAML",
                    help="sensor noise {position_m, heading_deg, yaw_rate_deg_s} (or a campaign spec's 'noise'): "
                         "the state messages then carry noisy position, heading and yaw rate, no velocities")
    ap.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                    help="simulated seconds per wall-clock second (the topside's must match); default 1")
    ap.add_argument("--link-timeout-s", type=float, default=RobotSettings.link_timeout_s, metavar="S",
                    help=f"failsafe: stop when nothing arrives for S simulated s; default "
                         f"{RobotSettings.link_timeout_s:g}")
    ap.add_argument("--command-timeout-s", type=float, default=RobotSettings.command_timeout_s, metavar="S",
                    help=f"failsafe: stop when no new command arrives for S simulated s; default "
                         f"{RobotSettings.command_timeout_s:g}")
    ap.add_argument("--state-hz", type=float, default=1 / RobotSettings.state_period_s, metavar="HZ",
                    help="state messages per simulated second; default 10")
    ap.add_argument("--tracker", metavar="URL",
                    help="udp://HOST:PORT: send position fixes there, as a camera tracker would, and leave the "
                         "position out of the state messages")
    ap.add_argument("--t-end", type=float, metavar="S", help="end after S simulated seconds (default: when stopped)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the radio's losses and the sensor noise; default 0")
    ap.add_argument("--out", type=Path, metavar="DIR", help="also write the true path (trajectory.csv) and "
                    "summary.json into DIR")
    ap.add_argument("--json", type=Path, metavar="PATH", help="write the summary JSON here")
    ap.add_argument("--quiet", action="store_true", help="print only the 'listening on' line")
    return ap.parse_args(argv)


def parse_start(text: str) -> tuple[float, float, float]:
    """``x,y,psi_deg`` as (x, y, psi_rad), or a one-line UserError."""
    parts = text.split(",")
    try:
        values = [float(v) for v in parts]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UserError(f"--start expects three comma-separated finite numbers x,y,psi_deg (m, m, deg); got {text!r}")
    return values[0], values[1], math.radians(values[2])


def load_noise(path: Path, seed: int) -> Sensor:
    """The sensor a noise file describes (a mapping, or a campaign spec with a 'noise' mapping)."""
    data = read_yaml(path)
    where = f"{path}"
    if "noise" in data:
        data, where = data["noise"], f"{path}: noise"
        if not isinstance(data, dict):
            raise UserError(f"{where}: expected a mapping with {', '.join(NOISE_KEYS)}")
    check_keys(data, where, required=NOISE_KEYS)
    sigma = [number(data[k], f"{where}: {k}", nonneg=True) for k in NOISE_KEYS]
    return Sensor(sigma[0], sigma[1], sigma[2], np.random.default_rng([seed, 1]))


def _nonneg(option: str, value: float) -> float:
    if not (math.isfinite(value) and value >= 0):
        raise UserError(f"{option} must be a finite number >= 0, got {value:g}")
    return value


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    check_writable(args.out, "--out", folder=True)
    check_writable(args.json, "--json")
    listen = parse_endpoint(args.listen, "--listen", schemes=("udp", "pty"))
    if listen.scheme == "udp" and not listen.is_loopback:
        raise UserError(f"--listen {args.listen!r}: the simulated robot listens on loopback only "
                        "(127.0.0.1, ::1 or localhost)")
    tracker = parse_endpoint(args.tracker, "--tracker", schemes=("udp",)) if args.tracker else None
    start = parse_start(args.start)
    k = check_time_scale(args.time_scale)
    if not (math.isfinite(args.loss) and 0 <= args.loss < 1):
        raise UserError(f"--loss must be a probability in [0, 1), got {args.loss:g}")
    latency = _nonneg("--latency-ms", args.latency_ms)
    jitter = _nonneg("--jitter-ms", args.jitter_ms)
    settings = RobotSettings(state_period_s=1 / positive("--state-hz", args.state_hz),
                             link_timeout_s=positive("--link-timeout-s", args.link_timeout_s),
                             command_timeout_s=positive("--command-timeout-s", args.command_timeout_s),
                             latency_s=latency / 1e3, jitter_s=jitter / 1e3, loss=args.loss, seed=args.seed,
                             t_end_s=positive("--t-end", args.t_end) if args.t_end is not None else None)
    params = load_params(args.config)
    sensor = load_noise(args.noise, args.seed) if args.noise else None
    transport = open_transport(listen, listen=True, option="--listen")
    fixes = open_transport(tracker, listen=False, option="--tracker") if tracker else None
    robot = SimRobot(params, transport, Clock(k), start, settings, args.fidelity, sensor, fixes,
                     record=args.out is not None,
                     on_first_command=None if args.quiet else
                     lambda t: print(f"first command at t = {t:.2f} s", flush=True))
    url = getattr(transport, "slave_url", transport.url)
    print(f"listening on {url}", flush=True)     # always: the topside's address
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: robot.stop())
    try:
        summary = robot.run()
    finally:
        transport.close()
        if fixes is not None:
            fixes.close()
    summary["url"] = url
    if args.out is not None:
        robot.trajectory().to_csv(args.out / "trajectory.csv")
        write_json(args.out / "summary.json", summary)
    if args.json:
        write_json(args.json, summary)
    if not args.quiet:
        s = summary
        ttf = "-" if s["time_to_failsafe_s"] is None else f"{s['time_to_failsafe_s']:.2f} s"
        print(f"kbctrl.robot: {s['t_end_s']:.1f} s simulated at time scale {k:g}; {s['commands_received']} commands "
              f"received, {s['commands_applied']} applied; {s['failsafe_stops']} failsafe stops (last after {ttf}); "
              f"final position ({s['final']['x_m']:.2f}, {s['final']['y_m']:.2f}) m", flush=True)
    return 0
