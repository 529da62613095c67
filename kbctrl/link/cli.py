"""``python -m kbctrl.link --waypoints course.yaml --robot udp://HOST:PORT``: the MPC steering a robot over a link.

The planner and the MPC run at their sample time against a robot (the Knifebot's radio
UART through ``serial:///dev/ttyUSB0?baud=57600``, or UDP; ``python -m kbctrl.robot`` is
the simulated one), with the line protocol of docs/protocol.md. ``--tracker`` takes the
positions from a camera tracker's fixes instead of the robot's state messages. On a lost
link, stale sensor data or an unsolvable step the topside commands the stop. Writes
trajectory.csv (the robot's reported states, in kbctrl.mpc's columns, so that
``kbctrl.identify --log`` reads it), log.csv (per sample) and summary.json into --out.
"""
from __future__ import annotations

from pathlib import Path

from kbctrl.comms.clock import Clock, check_time_scale
from kbctrl.comms.transport import open_transport, parse_endpoint
from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.link.topside import LinkSettings, Topside
from kbctrl.model.config import check_keys, number, read_yaml
from kbctrl.model.params import load_params
from kbctrl.mpc.course import load_course
from kbctrl.mpc.flags import add_setting_flags, setting_flags
from kbctrl.mpc.mission import T_MAX_HELP
from kbctrl.mpc.nmpc import DEFAULT_MPC_CONFIG, SOLVERS, load_mpc_settings
from kbctrl.options import add_config, add_fidelity, check_writable, default_out, positive
from kbctrl.progress import ProgressBar
from kbctrl.resources import shipped_names

NOISE_KEYS = ("position_m", "heading_deg", "yaw_rate_deg_s")


def parse_args(argv):
    ap = ArgumentParser(prog="python -m kbctrl.link", description=__doc__.splitlines()[0])
    ap.add_argument("--waypoints", type=Path, required=True,
                    help="course file (YAML), or the name of a shipped course ("
                    f"{', '.join(shipped_names('course'))})")
    ap.add_argument("--robot", required=True, metavar="URL",
                    help="udp://HOST:PORT or serial:///dev/ttyUSB0?baud=57600")
    ap.add_argument("--tracker", metavar="URL",
                    help="udp://HOST:PORT to listen on for a camera tracker's position fixes")
    ap.add_argument("--time-scale", type=float, default=1.0, metavar="K",
                    help="simulated seconds per wall-clock second (a simulated robot's --time-scale); default 1")
    add_config(ap)
    ap.add_argument("--mpc", type=Path, default=DEFAULT_MPC_CONFIG, help="MPC settings (YAML)")
    ap.add_argument("--solver", choices=SOLVERS, help="the NMPC's solver (default: the MPC config's, rti)")
    add_setting_flags(ap)
    add_fidelity(ap, "model fidelity of the MPC's prediction (default: paper)")
    ap.add_argument("--noise", type=Path, metavar="YAML",
                    help="the sensor noise the EKF assumes when the robot sends no velocities "
                         "{position_m, heading_deg, yaw_rate_deg_s} (default: configs/campaigns/noise.yaml's)")
    ap.add_argument("--t-max", type=float, help=T_MAX_HELP)
    ap.add_argument("--stale-s", type=float, default=LinkSettings.stale_s, metavar="S",
                    help=f"stop when a sample's state is this late (simulated s); default {LinkSettings.stale_s:g}")
    ap.add_argument("--link-timeout-s", type=float, default=LinkSettings.link_timeout_s, metavar="S",
                    help=f"stop when nothing comes from the robot for S simulated s; default "
                         f"{LinkSettings.link_timeout_s:g}")
    ap.add_argument("--connect-timeout-s", type=float, default=LinkSettings.connect_wall_s, metavar="S",
                    help=f"wall-clock seconds to wait for the robot; default {LinkSettings.connect_wall_s:g}")
    ap.add_argument("--out", type=Path, metavar="DIR", help="output folder (default: a new folder under ./runs/)")
    ap.add_argument("--json", type=Path, metavar="PATH", help="also write the summary JSON here")
    ap.add_argument("--quiet", action="store_true", help="no progress bar and no printed summary")
    return ap.parse_args(argv)


def load_noise(path: Path) -> dict:
    """The noise mapping of a file (or of a campaign spec's 'noise' entry)."""
    data = read_yaml(path)
    where = str(path)
    if "noise" in data:
        data, where = data["noise"], f"{path}: noise"
        if not isinstance(data, dict):
            raise UserError(f"{where}: expected a mapping with {', '.join(NOISE_KEYS)}")
    check_keys(data, where, required=NOISE_KEYS)
    return {k: number(data[k], f"{where}: {k}", nonneg=True) for k in NOISE_KEYS}


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    check_writable(args.out, "--out", folder=True)
    check_writable(args.json, "--json")
    robot = parse_endpoint(args.robot, "--robot")
    tracker = parse_endpoint(args.tracker, "--tracker", schemes=("udp",)) if args.tracker else None
    k = check_time_scale(args.time_scale)
    if args.t_max is not None:
        positive("--t-max", args.t_max)
    link = LinkSettings(stale_s=positive("--stale-s", args.stale_s),
                        link_timeout_s=positive("--link-timeout-s", args.link_timeout_s),
                        connect_wall_s=positive("--connect-timeout-s", args.connect_timeout_s))
    params = load_params(args.config)
    settings = load_mpc_settings(args.mpc, params, overrides=setting_flags(args))
    course = load_course(args.waypoints)
    noise = load_noise(args.noise) if args.noise else None
    out = args.out or default_out(f"link-{course.name}")
    fixes = open_transport(tracker, listen=True, option="--tracker") if tracker else None
    transport = open_transport(robot, listen=False, option="--robot")
    bar = ProgressBar(not args.quiet)

    def progress(t: float, mpc) -> None:
        n = mpc.course.n
        bar.show(len(mpc.reached_at_s) / n, f"t = {t:6.1f} s  waypoint {min(mpc.active + 1, n)}/{n}")
    try:
        top = Topside(params, settings, course, transport, Clock(k), link, tracker=fixes, solver=args.solver,
                      fidelity=args.fidelity, noise=noise, t_max_s=args.t_max, on_step=progress)
        res = top.run()
    finally:
        bar.close()
        transport.close()
        if fixes is not None:
            fixes.close()
    summary = res.summary()
    summary["waypoints_file"] = str(args.waypoints)
    paths = res.write(out)
    write_json(paths["summary"], summary)
    if args.json:
        write_json(args.json, summary)
    if args.quiet:
        return 0
    s = summary
    if s["clock_rate"] is not None and abs(s["clock_rate"] - 1) > 0.1:
        print(f"warning: the robot's clock ran at {s['clock_rate']:.2f} times the topside's: is --time-scale "
              f"the robot's?")
    state = "finished" if s["finished"] else f"NOT finished ({s['ended']})"
    rtt = s["link_latency_ms"]
    print(f"kbctrl.link [{s['solver']}, {s['estimator']}] {course.name} over {s['robot']} at time scale {k:g}: "
          f"{state}: {s['waypoints_reached']}/{s['waypoints_total']} waypoints in {s['time_s']:.1f} s")
    if rtt is not None:
        print(f"  round trip (wall clock): median {rtt['median']:.2f} ms, p99 {rtt['p99']:.2f} ms, "
              f"max {rtt['max']:.2f} ms over {rtt['samples']}")
    reasons = "; ".join(f"{f['t_s']:.1f} s: {f['reason']}" for f in s["failsafe_reasons"][:3])
    print(f"  {s['messages_lost']} messages lost, {s['failsafe_stops']} failsafe stops"
          f"{': ' + reasons if reasons else ''}")
    print(f"  cross-track RMS {s['cte_rms_m']:.3f} m, max {s['cte_max_m']:.3f} m; wrote {out}")
    return 0
