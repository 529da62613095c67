"""``python -m kbctrl.mpc --waypoints path.yaml``: steer the Knifebot through a course with the NMPC.

The MPC chooses f, x_br and alpha at every sample (configs/mpc.yaml); the plant
is integrated at 0.01 s with the input held in between. ``--fidelity`` picks the
model of both, the plant and the MPC's prediction (paper or coupled). Writes log.csv,
trajectory.csv and summary.json into --out (default a new folder under runs/),
and with --plot the figures. Every input file is checked before anything runs.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from kbctrl.errors import ArgumentParser, UserError
from kbctrl.io import write_json
from kbctrl.model.params import load_params
from kbctrl.mpc.course import load_course
from kbctrl.mpc.flags import add_setting_flags, setting_flags
from kbctrl.mpc.mission import T_MAX_HELP, default_t_max_s, run_mission
from kbctrl.mpc.nmpc import DEFAULT_MPC_CONFIG, SOLVERS, PathMPC, load_mpc_settings
from kbctrl.options import add_config, add_fidelity, add_outputs, check_writable, default_out
from kbctrl.progress import ProgressBar
from kbctrl.resources import shipped_names


def parse_args(argv):
    ap = ArgumentParser(prog="python -m kbctrl.mpc", description=__doc__.splitlines()[0])
    ap.add_argument("--waypoints", type=Path, required=True,
                    help="course file (YAML), or the name of a shipped course ("
                    f"{', '.join(shipped_names('course'))})")
    add_config(ap)
    ap.add_argument("--mpc", type=Path, default=DEFAULT_MPC_CONFIG, help="MPC settings (YAML)")
    ap.add_argument("--solver", choices=SOLVERS, help="the NMPC's solver (default: the MPC config's, rti)")
    add_fidelity(ap, "model fidelity of the plant and of the MPC's prediction (default: paper)")
    ap.add_argument("--t-max", type=float, help=T_MAX_HELP)
    ap.add_argument("--rays", action="store_true", help="keep x_br on the robot's ray positions k L_fin / 15")
    add_setting_flags(ap)
    add_outputs(ap)
    return ap.parse_args(argv)


class Progress:
    """The course run's progress: waypoints reached or time used, whichever is further."""

    def __init__(self, t_max_s: float, enabled: bool):
        self.t_max_s = t_max_s
        self.bar = ProgressBar(enabled)

    def __call__(self, t: float, mpc) -> None:
        n = mpc.course.n
        self.bar.show(max(len(mpc.reached_at_s) / n, t / self.t_max_s),
                      f"t = {t:6.1f} s  waypoint {min(mpc.active + 1, n)}/{n}  "
                      f"failures {mpc.failures}")

    def close(self) -> None:
        self.bar.close()


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    check_writable(args.out, "--out", folder=True)
    check_writable(args.json, "--json")
    params = load_params(args.config)
    settings = load_mpc_settings(args.mpc, params, overrides=setting_flags(args))
    course = load_course(args.waypoints)
    solver = args.solver or settings.solver
    if solver not in SOLVERS:
        raise UserError(f"--solver {solver!r}: expected one of {', '.join(SOLVERS)}")
    if args.t_max is not None and not (math.isfinite(args.t_max) and args.t_max > 0):
        raise UserError(f"--t-max must be a positive number of seconds, got {args.t_max:g}")
    out = args.out or default_out(course.name)
    mpc = PathMPC(params, settings, course, solver=solver, rays=args.rays, fidelity=args.fidelity)
    s0 = np.array([*course.start_xy_m, course.start_psi_rad, 0.0, 0.0, 0.0])
    t_max = args.t_max if args.t_max is not None else default_t_max_s(course, settings, mpc.planned_time_s(s0))

    progress = Progress(t_max, not args.quiet)
    # Without --t-max the run's own default, which a replan extends (the progress bar's scale stays the first).
    res = run_mission(params, course, settings, solver=solver, t_max_s=args.t_max, rays=args.rays,
                      on_step=progress, fidelity=args.fidelity, mpc=mpc)
    progress.close()
    summary = res.summary()
    summary.update({"waypoints_file": str(args.waypoints), "rays": args.rays})
    paths = res.write(out)
    write_json(paths["summary"], summary)
    if args.json:
        write_json(args.json, summary)
    if args.plot:
        from kbctrl.plots.mpc import plot_mission
        plot_mission(res, out)
    if args.quiet:
        return 0
    s = summary
    state = "finished" if s["finished"] else f"NOT finished within {s['t_max_s']:.0f} s"
    print(f"kbctrl.mpc [{solver}{', rays' if args.rays else ''}, {args.fidelity} fidelity] {course.name}: {state}: "
          f"{s['waypoints_reached']}/{s['waypoints_total']} waypoints in {s['time_s']:.1f} s")
    print(f"  cross-track RMS {s['cte_rms_m']:.3f} m, max {s['cte_max_m']:.3f} m; energy {s['energy_j']:.1f} J")
    print(f"  MPC step: median {s['solve_ms']['median']:.2f} ms, p95 {s['solve_ms']['p95']:.2f} ms, "
          f"p99 {s['solve_ms']['p99']:.2f} ms, max {s['solve_ms']['max']:.2f} ms over {s['n_steps']} steps; "
          f"{s['solver_failures']} solver failures; horizon {s['horizon']} x {s['dt_s']:g} s")
    if s["planned_time_s"] is not None:
        print(f"  planned {s['planned_time_s']:.1f} s; {s['replans']} replans, {s['missed_approaches']} missed "
              f"approaches, {s['aborted_approaches']} aborted")
    print(f"  solver's own input: largest bound/rate violation {s['max_constraint_violation']:.2e}, "
          f"{s['solver_inaccurate']} inaccurate solves; wrote {out}")
    return 0
