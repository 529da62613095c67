"""Benchmark: the real-time MPC (SQP-RTI with OSQP) against the IPOPT reference on the shipped courses.

``python benchmarks/bench_mpc.py [--fidelity paper|coupled|both] [COURSE ...]``

For each fidelity (the plant's and the MPC's model alike), course and solver: the MPC
step time (setting the parameters, solving, reading the result) as median, p95, p99 and
max over all steps after the first (warm-up), solver failures, and the closed-loop
quality: cross-track RMS, time to finish and the closed-loop cost (the sum of the MPC's
stage costs along the run). The line under each course gives the suboptimality of the
real-time iteration: the open-loop cost of its plan (rolled out through the model) against
the converged NLP's at the same states, sampled along the run (``rti_cost_gap``).
Also prints the one-off code-generation and compile time of the MPC's
QP function for each fidelity (measured in a fresh cache folder).
"""
import argparse
import os
import tempfile
import time

os.environ.setdefault("KBCTRL_CACHE", tempfile.mkdtemp(prefix="kbctrl-bench-"))

import numpy as np  # noqa: E402

from kbctrl.model import codegen  # noqa: E402
from kbctrl.model.params import load_params  # noqa: E402
from kbctrl.mpc.course import load_course  # noqa: E402
from kbctrl.mpc.mission import run_mission  # noqa: E402
from kbctrl.mpc.nmpc import build_ocp, load_mpc_settings  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--fidelity", choices=("paper", "coupled", "both"), default="both")
ap.add_argument("courses", nargs="*", default=["square", "zigzag", "uturn", "behind", "close"])
args = ap.parse_args()
FIDELITIES = ("paper", "coupled") if args.fidelity == "both" else (args.fidelity,)
params = load_params()
settings = load_mpc_settings(params=params)

for fid in FIDELITIES:
    gcc0 = sum(codegen.compile_seconds.values())
    t0 = time.perf_counter()
    build_ocp(settings, params, fid)
    print(f"{fid} OCP build with C code generation and gcc (empty cache): {time.perf_counter() - t0:.1f} s "
          f"(gcc: {sum(codegen.compile_seconds.values()) - gcc0:.1f} s)")
for fid in FIDELITIES:
    n = settings.stages(params, fid)
    print(f"{fid}: horizon {n} x {settings.dt_s} s = {n * settings.dt_s:g} s")
print()
head = (f"{'fidelity':8s} {'course':8s} {'solver':6s} {'median':>7s} {'p95':>7s} {'p99':>7s} {'max':>7s} {'fail':>5s} "
        f"{'steps':>6s} {'done':>5s} {'time s':>7s} {'cte rms':>8s} {'cost':>8s}")
print(head)
print("-" * len(head))
for fid in FIDELITIES:
    for name in args.courses:
        course = load_course(name)  # a shipped course by name
        rows = {}
        for solver in ("rti", "ipopt"):
            res = run_mission(params, course, settings, solver=solver, fidelity=fid)
            ms = 1e3 * res.log_solve_s[1:]
            s = res.summary()
            rows[solver] = s
            print(f"{fid:8s} {name:8s} {solver:6s} {np.median(ms):7.2f} {np.percentile(ms, 95):7.2f} "
                  f"{np.percentile(ms, 99):7.2f} {ms.max():7.2f} {s['solver_failures']:5d} {s['n_steps']:6d} "
                  f"{str(s['finished']):>5s} {s['time_s']:7.1f} {s['cte_rms_m']:8.3f} {s['closed_loop_cost']:8.2f}",
                  flush=True)
        gap = rows["rti"]["rti_cost_gap"]
        if gap is not None:
            print(f"{'':17s} rti open-loop cost against the converged NLP at the same states: median "
                  f"{100 * gap['median']:+.1f} %, p95 {100 * gap['p95']:+.1f} % ({gap['samples']} samples)")
print("\nstep times in ms; cost = sum of stage costs x dt along the closed loop (runs of different lengths:")
print("not a measure of suboptimality, which the open-loop gap at the same states is)")
