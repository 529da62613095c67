"""Benchmark: the real-time iteration's feedback phase and whole step against the real-time targets, and do-mpc.

``python benchmarks/bench_realtime.py [--qp NAME ...] [--fidelity paper|coupled] [--dompc-steps N] [COURSE ...]``

The targets (of the issue): feedback phase median <= 0.15 ms and p99 <= 0.5 ms; whole
step (feedback + preparation) median <= 0.5 ms and p99 <= 1.5 ms; kbctrl's whole-step
median at most 0.02 of do-mpc's step in the same run.

Printed, after an environment line (versions, cores, machine load from os.getloadavg(),
BLAS threads) so that readers can judge the noise:

1. For each QP solver (``--qp``, default osqp, daqp, hpipm, hpipm-qp, hpipm-cold and
   hpipm-abs, those installed; hpipm is the shipped HPIPM: speed mode at 1e-6, hot-started
   from each last solution, with the shipped ``rti_feedback: auto``, the sensitivity
   feedback: the QP solved in the preparation at the predicted state, the feedback its
   tangential predictor; hpipm-qp the same with ``rti_feedback: qp``, the feedback solving
   the QP at the measured state (the default before 2026-12-24); hpipm-cold that started
   cold; hpipm-abs its speed_abs mode started cold, the default before the hot start) and each
   course (default square, uturn, slalom, tank_square; ``--fidelity`` of the MPC's model
   and the plant alike, default paper) one closed-loop run (``run_mission``, the shipped
   settings with ``qp_solver`` set and ``cost_gap_every: 0``, so that no IPOPT reference
   solve runs between the steps; course by course, each solver in turn, so that the solvers
   too sample the machine over the same minutes): the feedback phase's median / p95 / p99 / max, the
   preparation's median / p99, the whole step's median / p99 / max (ms, all over the steps
   after the first, which includes the warm-up), steps, finished, the largest violation of
   the hard input constraints by the solver's own first inputs (``max_constraint_violation``),
   solver failures, unprepared steps and (sens) the feedbacks that were the predictor's
   (``sensitivity_feedbacks``). After the courses, one pooled line per solver: medians and p99 of
   all its runs' per-step times (``log_feedback_s``, ``log_preparation_s``, ``log_solve_s``
   of the MissionResult, each run's first step left out), PASS/FAIL against each target.
2. do-mpc (if importable; it is not a dependency of kbctrl) in the same process, interleaved
   with kbctrl's runs course by course: after each course's runs (every solver's), outside
   their timing, as many steps of do-mpc's own closed loop as the last of them took, so that
   do-mpc runs about as many steps as one kbctrl solver does and both sample this shared
   machine's speed over the same minutes (run one after the other, a machine whose speed moved
   by half between them moved the ratio by as much; runs too short for 100 such steps get the
   rest after them). ``--dompc-steps N`` runs N do-mpc steps after the kbctrl runs instead.
   (Until 2026-12-24 the chunks were 10 do-mpc steps after every 10 x solvers kbctrl steps:
   one kbctrl step in 10 x solvers then ran with the caches IPOPT had evicted, which set its
   p99: hpipm's whole step 1.83 ms that way against 1.29 with do-mpc after the runs, the same
   minute.)
   Printed: the median / p95 / p99 / max of ``MPC.make_step(x0)`` (ms), the first step left
   out; IPOPT's own wall time (``t_wall_total``, with CasADi's record_time) and iterations,
   median; steps without ``Solve_Succeeded`` / ``Solved_To_Acceptable_Level``; the largest
   hard-constraint violation of its inputs; then per QP solver the ratio kbctrl pooled
   whole-step median / do-mpc median, PASS/FAIL against 0.02. On each course the first
   solver's run follows a do-mpc chunk; its first step, left out as every run's is, takes
   the caches IPOPT left, and its next steps may still find some of them cold.

The do-mpc problem: a ``do_mpc.model.Model('discrete')`` whose state is (s, a_prev), the
vessel's six states and the input applied before (as kbctrl's augmented state), with the
next state ``(RK4(s, a), a)``: kbctrl's own ``rk4_step(model_for(params, fidelity), dt_s,
rk4_substeps)`` called with ``param_vector(params)`` and a zero current, as the OCP calls
it. Inputs f, x_br, alpha with kbctrl's bounds (f in [f_min_hz, f_max_hz], 0 <= x_br <=
L_fin, |alpha| <= alpha_max_deg); the same horizon and sample time; the rate limits
|a_k - a_{k-1}| <= rate dt as hard nonlinear constraints on (a_k, a_prev) and the
actuator coupling as do-mpc soft constraints with a linear penalty of w_slack per unit of
slack (kbctrl's exact L1 penalty; do-mpc keeps one slack per stage, as kbctrl does). The
cost is least squares with kbctrl's weights and kbctrl's 0.5 factor: stage term
0.5 (w_heading |h(psi) - h_ref|^2 + w_speed (u - u_ref)^2 + w_f (f - f_cruise)^2 +
w_x_br (x_br - x_br_nominal)^2 + w_alpha alpha^2), the rate penalties through
``set_rterm`` with weights 0.5 w_rate / dt^2 (kbctrl's ((a_k - a_{k-1}) / dt)^2 terms),
the terminal term the heading and speed part at stage N. IPOPT (do-mpc's default NLP
solver, MUMPS), print_level 0, warm_start_init_point yes (do-mpc passes the previous
solution and multipliers, unshifted). The closed loop runs on kbctrl's Simulator (RK4 at
0.01 s, input held over the sample, no current), the applied input the solver's clipped
to the bounds and rate limits, from rest at the origin.

Where it differs from kbctrl's problem: the guidance references are simpler: a
straight-then-turn heading reference in time (the start heading for 40 s, then 90 deg
to starboard, repeated; do-mpc's time-varying parameter gives each stage its own value, so a
turn shows in the horizon 10 s ahead) and the constant u_ref, where kbctrl's references
are line-of-sight on its predicted positions towards the course's waypoints. So do-mpc's
cost has no cross-track term (kbctrl's w_cross_track e^2), its speed error is through
the ground in still water (kbctrl's is through the water with the estimated current, zero
here too), and there is no waypoint logic; kbctrl's terminal stage also carries the input
regularisation at a_{N-1}. kbctrl's RTI adds a Levenberg-Marquardt term on its step
(rti_step_damping) and solves one QP per step, where IPOPT solves the NLP (exact Hessian,
not Gauss-Newton) to convergence. kbctrl projects its applied input onto the bounds, rate
limits and coupling exactly; the do-mpc loop clips to the bounds and rate limits only (its
coupling is soft). kbctrl's whole step includes its guidance (the default planned path's
references on the predicted positions), do-mpc's make_step its own Python bookkeeping (the time-varying
parameters, its data log). The cost is comparable, not identical.

OpenBLAS, OpenMP and MKL are held to one thread (before numpy is imported): the daqp
backend condenses with numpy, and BLAS threads on a shared two-core box slowed it 30x.
"""
import argparse
import math
import os
import platform
import sys
import tempfile
import time
import warnings

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"
os.environ.setdefault("KBCTRL_CACHE", tempfile.mkdtemp(prefix="kbctrl-bench-"))

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

from kbctrl.model.dynamics import NC, NU, NX, model_for, param_vector  # noqa: E402
from kbctrl.model.integrators import rk4_step  # noqa: E402
from kbctrl.model.params import load_params  # noqa: E402
from kbctrl.mpc.course import load_course  # noqa: E402
from kbctrl.mpc.mission import run_mission  # noqa: E402
from kbctrl.mpc.nmpc import HARD_CONSTRAINTS, coupling_terms, input_violations, load_mpc_settings  # noqa: E402
from kbctrl.mpc.qp import QP_SOLVERS, available_qp_solvers, hpipm_blasfeo  # noqa: E402
from kbctrl.sim.simulator import Simulator  # noqa: E402
from kbctrl.sim.steady import steady_state  # noqa: E402

FEEDBACK_MEDIAN_MS, FEEDBACK_P99_MS = 0.15, 0.5
STEP_MEDIAN_MS, STEP_P99_MS = 0.5, 1.5
DOMPC_RATIO = 0.02
LEG_S = 40.0   # do-mpc's heading reference: straight this long, then 90 deg to starboard

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
# hpipm: the shipped HPIPM (rti_feedback auto: the sensitivity feedback); hpipm-qp: with rti_feedback qp, the
# feedback solving the QP; hpipm-cold: that without its hot start; hpipm-abs: its speed_abs mode, cold (the
# default before); hpipm-budget: the advanced-step preparation within a budget of 8 interior-point iterations
# a sample (an option)
VARIANTS = {"hpipm-qp": ("hpipm", {"rti_feedback": "qp"}),
            "hpipm-budget": ("hpipm", {"preparation_budget_iterations": 8}),
            "hpipm-cold": ("hpipm", {"rti_feedback": "qp", "hpipm_hot_start": False}),
            "hpipm-abs": ("hpipm", {"rti_feedback": "qp", "hpipm_mode": "speed_abs", "hpipm_hot_start": False})}
ap.add_argument("--qp", nargs="+", choices=QP_SOLVERS + tuple(VARIANTS),
                default=["osqp", "daqp", "hpipm", "hpipm-qp", "hpipm-cold", "hpipm-abs"],
                help="the RTI's QP solvers (default osqp daqp hpipm hpipm-qp hpipm-cold hpipm-abs; hpipm: the "
                     "shipped HPIPM, its sensitivity feedback; hpipm-qp: with rti_feedback qp; hpipm-cold: that "
                     "without the hot start; hpipm-abs: its speed_abs mode, cold; hpipm-budget: with "
                     "preparation_budget_iterations 8)")
ap.add_argument("--fidelity", choices=("paper", "coupled"), default="paper")
ap.add_argument("--dompc-steps", type=int, default=0,
                help="run this many do-mpc steps after the kbctrl runs (default: between the courses, about "
                     "as many as one solver's)")
ap.add_argument("courses", nargs="*", default=["square", "uturn", "slalom", "tank_square"])
args = ap.parse_args()
fid = args.fidelity
params = load_params()


def verdict(value: float, limit: float) -> str:
    return "PASS" if value <= limit else "FAIL"


print(f"python {platform.python_version()}, numpy {np.__version__}, casadi {ca.__version__}, "
      f"{platform.machine()}, {os.cpu_count()} cores, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} "
      f"(1/5/15 min); OPENBLAS/OMP/MKL_NUM_THREADS=1; HPIPM on {hpipm_blasfeo()}", flush=True)
installed = available_qp_solvers()
solvers = [q for q in args.qp if VARIANTS.get(q, (q,))[0] in installed]
for q in args.qp:
    if VARIANTS.get(q, (q,))[0] not in installed:
        print(f"qp solver {q}: its package is not installed, skipped", flush=True)
settings0 = load_mpc_settings(params=params).for_model(params, fid)   # the horizon kbctrl's MPC of this model runs
print(f"fidelity {fid}; horizon {settings0.horizon} x {settings0.dt_s} s; targets: feedback median <= "
      f"{FEEDBACK_MEDIAN_MS} ms, p99 <= {FEEDBACK_P99_MS} ms; whole step median <= {STEP_MEDIAN_MS} ms, "
      f"p99 <= {STEP_P99_MS} ms; <= {DOMPC_RATIO} of do-mpc")
print("times in ms over each run's steps after the first (warm-up); viol = max_constraint_violation\n")

# ---------------------------------------------------------------- do-mpc on the same vessel
try:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # its optional features (ONNX, OPC UA, PyTorch) warn on import
        import do_mpc
except ImportError:
    do_mpc = None
    print("do-mpc is not importable (pip install do-mpc): its comparison is skipped", flush=True)


def make_dompc():
    """do-mpc's controller for the vessel, and the start of its closed loop."""
    st = settings0
    dt = st.dt_s
    step_fn = rk4_step(model_for(params, fid), dt, st.rk4_substeps)
    f_cruise = st.u_ref_m_s / steady_state(params, (1.0, 0.0, 0.0), fid).u
    a_max = math.radians(st.alpha_max_deg)
    lo = np.array([st.f_min_hz, 0.0, -a_max])
    hi = np.array([st.f_max_hz, params.l_fin_m, a_max])
    t_setup = time.perf_counter()
    model = do_mpc.model.Model("discrete")
    model.set_variable("_x", "s", (NX, 1))
    model.set_variable("_x", "a_prev", (NU, 1))
    for name in ("f", "x_br", "alpha"):
        model.set_variable("_u", name)
    model.set_variable("_tvp", "psi_ref")
    # The rhs from the model's own symbols (do-mpc's structures are the variables its Functions take).
    u_sym = ca.vertcat(model.u["f"], model.u["x_br"], model.u["alpha"])
    model.set_rhs("s", step_fn(model.x["s"], u_sym, ca.DM(param_vector(params)), ca.DM.zeros(NC)))
    model.set_rhs("a_prev", u_sym)
    model.setup()
    xs, a_prev_sym, psi_ref = model.x["s"], model.x["a_prev"], model.tvp["psi_ref"]
    f_sym, x_br_sym, alpha_sym = model.u["f"], model.u["x_br"], model.u["alpha"]
    a_sym = ca.vertcat(f_sym, x_br_sym, alpha_sym)
    psi, u = xs[2], xs[3]
    tracking = 0.5 * (st.w_heading * ((ca.cos(psi) - ca.cos(psi_ref)) ** 2 + (ca.sin(psi) - ca.sin(psi_ref)) ** 2)
                      + st.w_speed * (u - st.u_ref_m_s) ** 2)
    regularisation = 0.5 * (st.w_f * (f_sym - f_cruise) ** 2 + st.w_x_br * (x_br_sym - st.x_br_nominal_m) ** 2
                            + st.w_alpha * alpha_sym ** 2)
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = st.horizon
    mpc.settings.t_step = dt
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts.update({"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0,
                                     "ipopt.warm_start_init_point": "yes", "record_time": True})
    mpc.set_objective(lterm=tracking + regularisation, mterm=tracking)
    mpc.set_rterm(f=0.5 * st.w_rate_f / dt ** 2, x_br=0.5 * st.w_rate_x_br / dt ** 2,
                  alpha=0.5 * st.w_rate_alpha / dt ** 2)
    for i, name in enumerate(("f", "x_br", "alpha")):
        mpc.bounds["lower", "_u", name] = lo[i]
        mpc.bounds["upper", "_u", name] = hi[i]
    rates = st.rates
    mpc.set_nl_cons("rate_up", a_sym - a_prev_sym, ub=rates)
    mpc.set_nl_cons("rate_down", a_prev_sym - a_sym, ub=rates)
    starboard, port = coupling_terms(x_br_sym, alpha_sym, params.coupling_limit_m)
    mpc.set_nl_cons("coupling", ca.vertcat(starboard, port), ub=0.0, soft_constraint=True, penalty_term_cons=st.w_slack)
    tvp = mpc.get_tvp_template()


    def tvp_fun(t_now):
        t0 = float(np.asarray(t_now).ravel()[0])
        for k in range(st.horizon + 1):
            tvp["_tvp", k, "psi_ref"] = 0.5 * math.pi * math.floor((t0 + k * dt) / LEG_S)
        return tvp


    mpc.set_tvp_fun(tvp_fun)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)   # casadi 3.8's note on numpy calls inside do-mpc's checks
        mpc.setup()
    a_prev = np.array([0.0, st.x_br_nominal_m, 0.0])   # kbctrl's start input
    s = np.zeros(NX)
    mpc.x0 = np.r_[s, a_prev]
    mpc.u0 = a_prev
    mpc.set_initial_guess()
    t_setup = time.perf_counter() - t_setup
    return mpc, t_setup, st, dt, lo, hi, rates


class DompcLoop:
    """do-mpc's closed loop on kbctrl's Simulator, advanced a few steps at a time between kbctrl's."""

    def __init__(self):
        self.mpc, self.t_setup, st, self.dt, self.lo, self.hi, self.rates = make_dompc()
        self.plant = Simulator(params, fid)
        self.n_sub = int(round(self.dt / self.plant.dt_s))
        self.s = np.zeros(NX)
        self.a_prev = np.array([0.0, st.x_br_nominal_m, 0.0])   # kbctrl's start input
        self.k = 0
        self.times, self.wall, self.iters, self.a_raw, self.a_before, self.psi_err, self.surge = ([] for _ in range(7))
        self.bad = 0

    def run(self, n: int) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            for _ in range(n):
                s, a_prev, dt = self.s, self.a_prev, self.dt
                self.psi_err.append(math.remainder(s[2] - 0.5 * math.pi * math.floor(self.k * dt / LEG_S), 2 * math.pi))
                self.surge.append(s[3])
                x0 = np.r_[s, a_prev].reshape(-1, 1)
                t0 = time.perf_counter()
                a = self.mpc.make_step(x0).ravel()
                self.times.append(time.perf_counter() - t0)
                stats = self.mpc.solver_stats
                self.wall.append(stats.get("t_wall_total", np.nan))
                self.iters.append(stats.get("iter_count", 0))
                self.bad += stats.get("return_status") not in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
                self.a_raw.append(a.copy())
                self.a_before.append(a_prev.copy())
                a = np.clip(np.clip(a, a_prev - self.rates, a_prev + self.rates), self.lo, self.hi)
                self.s = self.plant.advance(s, a, self.n_sub)[-1]
                self.a_prev = a
                self.k += 1


dompc = DompcLoop() if do_mpc is not None else None


head = (f"{'qp':10s} {'course':11s} | {'fb med':>6s} {'p95':>6s} {'p99':>6s} {'max':>6s} | {'prep med':>8s} "
        f"{'p99':>6s} | {'step med':>8s} {'p99':>6s} {'max':>6s} | {'steps':>5s} {'done':>5s} {'time s':>6s} "
        f"{'viol':>8s} {'fail':>4s} {'unprep':>6s} {'sens':>5s}")
print(head)
print("-" * len(head), flush=True)
logs: dict[str, dict[str, list[np.ndarray]]] = {qp: {"fb": [], "prep": [], "step": []} for qp in solvers}
run_settings = {}
for qp in solvers:
    qp_name, extra = VARIANTS.get(qp, (qp, {}))
    run_settings[qp] = load_mpc_settings(params=params, overrides={"qp_solver": qp_name, "cost_gap_every": 0, **extra})
# Course by course, every solver in turn: the solvers, too, sample the machine over the same minutes.
for name in args.courses:
    for qp in solvers:
        res = run_mission(params, load_course(name), run_settings[qp], solver="rti", fidelity=fid)
        s = res.summary()
        fb, prep, step = (1e3 * res.log_feedback_s[1:], 1e3 * res.log_preparation_s[1:], 1e3 * res.log_solve_s[1:])
        logs[qp]["fb"].append(fb)
        logs[qp]["prep"].append(prep)
        logs[qp]["step"].append(step)
        print(f"{qp:10s} {name:11s} | {np.median(fb):6.3f} {np.percentile(fb, 95):6.3f} {np.percentile(fb, 99):6.3f} "
              f"{fb.max():6.3f} | {np.median(prep):8.3f} {np.percentile(prep, 99):6.3f} | {np.median(step):8.3f} "
              f"{np.percentile(step, 99):6.3f} {step.max():6.3f} | {s['n_steps']:5d} {str(s['finished']):>5s} "
              f"{s['time_s']:6.1f} {s['max_constraint_violation']:8.1e} {s['solver_failures']:4d} "
              f"{s['unprepared_steps']:6d} {s['sensitivity_feedbacks']:5d}", flush=True)
    if dompc is not None and not args.dompc_steps:
        # do-mpc between the courses, about one kbctrl run's worth: both sample the machine over the same minutes
        dompc.run(s["n_steps"])
    print(flush=True)
pooled: dict[str, dict[str, np.ndarray]] = {}
for qp in solvers:
    pooled[qp] = {k: np.concatenate(v) for k, v in logs[qp].items()}
    p = pooled[qp]
    fb_med, fb_p99 = float(np.median(p["fb"])), float(np.percentile(p["fb"], 99))
    st_med, st_p99 = float(np.median(p["step"])), float(np.percentile(p["step"], 99))
    print(f"{qp:10s} pooled over {len(p['step'])} steps: feedback median {fb_med:.3f} "
          f"{verdict(fb_med, FEEDBACK_MEDIAN_MS)}, p99 {fb_p99:.3f} {verdict(fb_p99, FEEDBACK_P99_MS)}; "
          f"preparation median {np.median(p['prep']):.3f}, p99 {np.percentile(p['prep'], 99):.3f}; "
          f"whole step median {st_med:.3f} {verdict(st_med, STEP_MEDIAN_MS)}, p99 {st_p99:.3f} "
          f"{verdict(st_p99, STEP_P99_MS)}", flush=True)
print(flush=True)

if dompc is None:
    sys.exit(0)
if args.dompc_steps:
    dompc.run(args.dompc_steps)
elif len(dompc.times) < 100:
    # runs too short to interleave enough of do-mpc: the rest after them
    dompc.run(100 - len(dompc.times))
ms = 1e3 * np.array(dompc.times[1:])
st = settings0
viol = input_violations(np.array(dompc.a_raw), np.array(dompc.a_before), st, params)
dompc_med = float(np.median(ms))
psi_rms_deg = math.degrees(float(np.sqrt(np.mean(np.square(dompc.psi_err)))))
print(f"do-mpc {do_mpc.__version__} (IPOPT, MUMPS; set up in {dompc.t_setup:.1f} s): {len(ms)} steps after the first, "
      f"legs of {LEG_S:g} s with 90 deg turns; heading error rms {psi_rms_deg:.1f} "
      f"deg, median surge {np.median(dompc.surge):.3f} m/s (u_ref {st.u_ref_m_s:g})")
print(f"do-mpc make_step: median {dompc_med:.2f}, p95 {np.percentile(ms, 95):.2f}, p99 {np.percentile(ms, 99):.2f}, "
      f"max {ms.max():.2f} ms; IPOPT t_wall_total median {1e3 * np.nanmedian(dompc.wall[1:]):.2f} ms, "
      f"iterations median {np.median(dompc.iters[1:]):.0f}; not converged {dompc.bad}; "
      f"viol {max(viol[c] for c in HARD_CONSTRAINTS):.1e}")
for qp in solvers:
    med = float(np.median(pooled[qp]["step"]))
    ratio = med / dompc_med
    print(f"{qp:10s} whole-step median / do-mpc median: {med:.3f} / {dompc_med:.2f} = {ratio:.4f} "
          f"{verdict(ratio, DOMPC_RATIO)} (<= {DOMPC_RATIO}; {1 / ratio:.0f}x faster)", flush=True)
