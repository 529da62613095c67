"""Benchmark: precision manoeuvring on tank courses, against the reference planner.

``python benchmarks/bench_manoeuvre.py [--fidelity paper|coupled|both] [--guidance plan|los|both]
[--random N [--seed S]] [--set KEY=VALUE ...] [--config VESSEL.yaml] [COURSE ...]``

For each course: finished or not, the time sailed, the reference time (the fastest Dubins or
Reeds-Shepp path through the waypoints' centres at the model's minimum turning radii with no
margin, the issue's 0.14 m/s forwards and 0.084 m/s backwards (the steady speed at f = -1 Hz)
whatever the MPC's own speeds, 72 headings per waypoint), their ratio (the target is at most 1.25),
the same planner's time at the MPC's own speeds (``own s``: plan_speed_m_s forwards, the speed at
its f_min backwards; the bound a vessel with these limits could reach through the centres with an
instant yaw rate), ``steer s``: the reference with backing arcs only where the model steers
astern (``kbctrl.plan.turning.steers_astern``: the paper model does, so there it is the reference;
the coupled one backs along straights only, its unstable Munk mode turning it against the fin), a
reference the vessel can sail; the MPC's own planned time, replans, missed approaches
(re-approaches of a waypoint whose circle the vessel missed: a loop-back), aborted approaches
(approaches replanned before the waypoint, the MPC's prediction passing outside its circle:
``plan_abort_stages``), the solver's own
largest bound/rate violation before projection, inaccurate solves, the RTI's open-loop cost
gap to the converged NLP (median, p95) and the MPC step time (median, p99).

After the courses, per fidelity and guidance: the time ratios (median, max, count over 1.25),
and a ``targets`` line with the issue's other targets, each PASS or FAIL: every course
finished; the largest violation of a bound or rate limit by the solver's own first input at
most 1e-4; and the step, per run (median at most 1 ms and p99 at most 5 ms: the runs that miss
each) and pooled over all the runs' steps (median, p99). The step times are wall times: on a
loaded machine (benchmarks side by side) they are loaded too. The first sample's preparation
before the start (the summary's ``start_preparation_ms``) is not a step.

``--random N`` runs N tank courses drawn from ``--seed`` instead of the shipped ones, as a check on
courses nobody tuned for: 3 to 5 waypoints, each 0.7 to 2.5 m on from the last at a heading that
turns by up to 160 deg, acceptance circles of 0.25, 0.3 or 0.4 m, the start heading uniform.

``--config`` runs another vessel (a knifebot.yaml of its own). Its reference keeps the issue's
wave frequencies, so its speeds are that vessel's steady speeds there (the shipped vessel's
0.14 and 0.084 m/s scaled by the ratio of the straight speeds per Hz of the two).

``--set KEY=VALUE`` (repeatable) replaces one of mpc.yaml's settings for every run (checked as
a settings file is), to compare settings on the same courses: e.g. ``--set hpipm_hot_start=false``.
"""
import argparse
import dataclasses
import math
import os
import tempfile

os.environ.setdefault("KBCTRL_CACHE", tempfile.mkdtemp(prefix="kbctrl-bench-"))

import numpy as np  # noqa: E402

from kbctrl.errors import UserError  # noqa: E402
from kbctrl.model.params import load_params  # noqa: E402
from kbctrl.mpc.course import Course, load_course  # noqa: E402
from kbctrl.mpc.flags import parse_set  # noqa: E402
from kbctrl.mpc.mission import run_mission  # noqa: E402
from kbctrl.mpc.nmpc import load_mpc_settings, speed_per_hz  # noqa: E402
from kbctrl.plan.planner import plan_course  # noqa: E402
from kbctrl.plan.turning import steers_astern, turn_limits  # noqa: E402

STEP_MEDIAN_MS, STEP_P99_MS, VIOLATION_MAX = 1.0, 5.0, 1e-4   # the targets


def verdict(ok: bool) -> str:
    return "PASS" if ok else "FAIL"


TANK = ["tank_uturn", "inside", "lawnmower", "slalom", "astern", "tank_square"]
WIDE = ["square", "zigzag", "uturn", "behind", "close"]

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--fidelity", choices=("paper", "coupled", "both"), default="paper")
ap.add_argument("--guidance", choices=("plan", "los", "both"), default="both")
ap.add_argument("--random", type=int, default=0, metavar="N", help="N random tank courses instead of the shipped ones")
ap.add_argument("--seed", type=int, default=0, help="seed of the random courses (default 0)")
ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                help="replace an mpc.yaml setting for every run (repeatable), e.g. hpipm_hot_start=false")
ap.add_argument("--config", default=None, metavar="VESSEL.yaml", help="the vessel (default: the shipped knifebot.yaml)")
ap.add_argument("courses", nargs="*", default=TANK + WIDE)
args = ap.parse_args()
try:
    params = load_params(args.config) if args.config else load_params()
except UserError as err:
    ap.error(str(err))
try:
    overrides = parse_set(args.set)
    base = load_mpc_settings(params=params, overrides=overrides)
except UserError as err:
    ap.error(str(err))
if overrides:
    print("settings replaced: " + ", ".join(f"{k}={v!r}" for k, v in overrides.items()))
fids = ("paper", "coupled") if args.fidelity == "both" else (args.fidelity,)
guid = ("plan", "los") if args.guidance == "both" else (args.guidance,)


def random_course(seed: int, i: int) -> Course:
    """Tank course i of the seed: a random walk of 3-5 waypoints (see the module's docstring)."""
    rng = np.random.default_rng([seed, i])
    heading, xy, pts = rng.uniform(-math.pi, math.pi), np.zeros(2), []
    for _ in range(int(rng.integers(3, 6))):
        heading += rng.uniform(-math.radians(160), math.radians(160))
        xy = xy + rng.uniform(0.7, 2.5) * np.array([math.cos(heading), math.sin(heading)])
        pts.append(xy.tolist())
    return Course.from_waypoints(pts, start=(0.0, 0.0), start_psi_deg=float(rng.uniform(-180.0, 180.0)),
                                 acceptance_radius_m=float(rng.choice([0.25, 0.3, 0.4])), name=f"rand{seed}-{i}")


courses = ([random_course(args.seed, i) for i in range(args.random)] if args.random > 0
           else [load_course(name) for name in args.courses])


# The reference planner's speeds, fixed (not the MPC's settings): the 0.14 m/s forwards (the
# shipped vessel's steady speed at f = 1.7 Hz) and the steady speed at f = -1 Hz backwards (0.084 m/s),
# another vessel's (--config) at the same wave frequencies. The MPC's plan may be sailed faster
# (plan_speed_m_s) and back faster (f_min_hz); the "own" reference uses those.
REFERENCE_SPEED_M_S = 0.14 * speed_per_hz(params) / speed_per_hz(load_params())
REFERENCE_F_REVERSE_HZ = -1.0
if args.config:
    print(f"vessel {args.config}: reference {REFERENCE_SPEED_M_S:.3f} m/s forwards, "
          f"{-REFERENCE_F_REVERSE_HZ * speed_per_hz(params):.3f} m/s backing")


def reference_time(course, fid, speed_m_s: float = REFERENCE_SPEED_M_S,
                   f_reverse_hz: float = REFERENCE_F_REVERSE_HZ, steerable: bool = False) -> float:
    lim = turn_limits(params, u_ref_m_s=speed_m_s, f_min_hz=f_reverse_hz, alpha_max_deg=base.alpha_max_deg,
                      fidelity=fid)
    if steerable:
        lim = dataclasses.replace(lim, reverse_arcs=steers_astern(params, f_reverse_hz, base.alpha_max_deg, fid))
    start = (*course.start_xy_m, course.start_psi_rad)
    return min(plan_course(start, course.waypoints_m, lim, headings=72, reverse=rev).time_s for rev in (False, True))


head = (f"{'fidelity':8s} {'guidance':8s} {'course':11s} {'done':>5s} {'time s':>7s} {'ref s':>6s} {'ratio':>6s} "
        f"{'own s':>6s} {'steer s':>7s} {'plan s':>7s} {'replan':>6s} {'missed':>6s} {'abort':>5s} {'viol':>8s} "
        f"{'inacc':>5s} {'gap med':>8s} {'gap p95':>8s} {'ms med':>6s} {'ms p99':>6s}")
print(head)
print("-" * len(head))
for fid in fids:
    ratios: dict[str, list[float]] = {g: [] for g in guid}
    finished: dict[str, int] = {g: 0 for g in guid}
    worst_viol: dict[str, float] = {g: 0.0 for g in guid}
    step_ms: dict[str, list[np.ndarray]] = {g: [] for g in guid}
    own_ratios: dict[str, list[float]] = {g: [] for g in guid}
    steer_ratios: dict[str, list[float]] = {g: [] for g in guid}
    for course in courses:
        name = course.name
        ref = reference_time(course, fid)
        own = reference_time(course, fid, base.plan_speed_m_s, base.f_min_hz)
        steer = reference_time(course, fid, steerable=True)
        for g in guid:
            res = run_mission(params, course, base.replace(guidance=g), fidelity=fid)
            s = res.summary()
            ratio = s["time_s"] / ref
            finished[g] += bool(s["finished"])
            worst_viol[g] = max(worst_viol[g], s["max_constraint_violation"])
            step_ms[g].append(1e3 * res.log_solve_s)
            if s["finished"]:
                ratios[g].append(ratio)
                own_ratios[g].append(s["time_s"] / own)
                steer_ratios[g].append(s["time_s"] / steer)
            gap = s["rti_cost_gap"] or {"median": float("nan"), "p95": float("nan")}
            plan = f"{s['planned_time_s']:7.1f}" if s["planned_time_s"] is not None else f"{'-':>7s}"
            print(f"{fid:8s} {g:8s} {name:11s} {'yes' if s['finished'] else 'NO':>5s} {s['time_s']:7.1f} {ref:6.1f} "
                  f"{ratio:6.2f} {own:6.1f} {steer:7.1f} {plan} {s['replans']:6d} {s['missed_approaches']:6d} "
                  f"{s['aborted_approaches']:5d} {s['max_constraint_violation']:8.1e} {s['solver_inaccurate']:5d} "
                  f"{100 * gap['median']:7.1f}% "
                  f"{100 * gap['p95']:7.1f}% {s['solve_ms']['median']:6.2f} {s['solve_ms']['p99']:6.2f}", flush=True)
    for g in guid:
        r, own_r, steer_r = ratios[g], own_ratios[g], steer_ratios[g]
        over = sum(x > 1.25 for x in r)
        print(f"{fid} {g}: finished {len(r)}/{len(courses)}; time / reference over the finished: "
              f"median {np.median(r) if r else float('nan'):.2f}, max {max(r) if r else float('nan'):.2f}; "
              f"over 1.25: {over}; time / own-speed reference: median "
              f"{np.median(own_r) if r else float('nan'):.2f}, max {max(own_r) if r else float('nan'):.2f}; "
              f"time / steerable reference: median {np.median(steer_r) if r else float('nan'):.2f}, "
              f"max {max(steer_r) if r else float('nan'):.2f}, over 1.25: {sum(x > 1.25 for x in steer_r)}")
        runs_ms = step_ms[g]
        slow_med = sum(float(np.median(x)) > STEP_MEDIAN_MS for x in runs_ms)
        slow_p99 = sum(float(np.percentile(x, 99)) > STEP_P99_MS for x in runs_ms)
        pooled = np.concatenate(runs_ms)
        print(f"{fid} {g} targets: finished {finished[g]}/{len(courses)} {verdict(finished[g] == len(courses))}; "
              f"time over 1.25 of the reference: {over} {verdict(over == 0)}; solver's own violation max "
              f"{worst_viol[g]:.1e} {verdict(worst_viol[g] <= VIOLATION_MAX)}; runs with a step median over "
              f"{STEP_MEDIAN_MS:g} ms: {slow_med} {verdict(slow_med == 0)}, with a p99 over {STEP_P99_MS:g} ms: "
              f"{slow_p99} {verdict(slow_p99 == 0)}; pooled over {len(pooled)} steps: median "
              f"{np.median(pooled):.2f}, p99 {np.percentile(pooled, 99):.2f} ms", flush=True)
