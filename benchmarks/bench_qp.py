"""Benchmark: the QP backends of kbctrl.mpc.qp on the real-time iteration's own QPs.

``python benchmarks/bench_qp.py [--repeats R] [--qp NAME[:key=value,...] ...] [COURSE ...]``

The QPs are recorded from closed-loop runs of the MPC (RTI with the shipped settings:
HPIPM, hot-started; paper fidelity) on the courses: at every step the QP data (Hx, q,
Ax, lo, hi) at the linearisation point, with the measured initial state in its init
rows. Every backend then solves each course's sequence in order, set up at its first
QP, so warm and hot starts behave as in the closed loop (the sequence itself is the
shipped solver's: a backend's own plans would give other QPs). The default backends:
OSQP at its shipped and a tight tolerance, HPIPM as shipped (hot-started), the same
cold, its speed_abs mode cold (the default before the hot start), and the optional
solvers installed. Per step:

* ``prep``: ``update(Px, Ax, q, l, u)``, the new matrices (condensing, for daqp and
  qpoases: what the RTI can do before the measurement arrives);
* ``feedback``: ``solve()`` (for the condensed backends the initial state's terms and
  the solve; for the others the whole solve);
* timings are the per-step median over ``--repeats`` runs of the sequence, then
  median / p95 / p99 / max over the steps, in ms;
* ``viol``: the largest violation of the input bounds and rate limits by the solver's
  own first input (``w_bar[a_0] + x[a_0]`` against the exact initial ``a_prev``);
* ``dx``: max |x - x_ref| over the steps, x_ref from Clarabel at 1e-10;
  ``dJ``: max |J(x) - J(x_ref)| / (1 + |J(x_ref)|) of the QP's objective;
* ``fail``: steps without a solution (ok false);
* the second table splits feedback time, iterations and dx by whether an input bound,
  rate limit or coupling row is active at the reference (the slacks' own bounds,
  active whenever the coupling holds, do not count).

OpenBLAS is held to one thread (OPENBLAS_NUM_THREADS=1 unless set): on a shared
two-core box its threads made a 125 x 359 x 125 product 30 times slower.
"""
import argparse
import os
import tempfile
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("KBCTRL_CACHE", tempfile.mkdtemp(prefix="kbctrl-bench-"))

import numpy as np  # noqa: E402

from kbctrl.model.params import load_params  # noqa: E402
from kbctrl.mpc.course import load_course  # noqa: E402
from kbctrl.mpc.mission import run_mission  # noqa: E402
from kbctrl.mpc.nmpc import HARD_CONSTRAINTS, NX, NZ, PathMPC, _csc, input_violations, load_mpc_settings  # noqa: E402
from kbctrl.mpc.qp import OCPStructure, available_qp_solvers, hpipm_blasfeo, make_qp  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--repeats", type=int, default=3, help="runs of each sequence; timings are per-step medians")
ap.add_argument("--qp", action="append", default=None,
                help="a backend, optionally with settings: osqp:eps=1e-5 (repeatable; default all installed)")
ap.add_argument("--every", type=int, default=1, help="keep every k-th QP of each run (faster, weaker warm starts)")
ap.add_argument("courses", nargs="*", default=["square", "uturn", "slalom", "tank_square"])
args = ap.parse_args()
params = load_params()
settings = load_mpc_settings(params=params)


class RecordingMPC(PathMPC):
    """The MPC noting each step's measured initial state (the QP's init rows: the RTI's feedback)."""

    z_now: np.ndarray

    def __call__(self, t, s):
        self.z_now = np.r_[np.asarray(s, dtype=float), self.a_prev]
        return super().__call__(t, s)


def record(course_name: str) -> dict:
    """The QPs of one closed-loop run: at each solve the last linearisation (qp_data), the measured initial state."""
    course = load_course(course_name)
    mpc = RecordingMPC(params, settings, course, solver="rti")
    o, solver = mpc.ocp, mpc.solver
    lb = np.concatenate([o.lbg, o.lbx[o.bound_idx]])
    ub = np.concatenate([o.ubg, o.ubx[o.bound_idx]])
    rec: list[tuple] = []
    last: list = [None]
    depth = [0]
    native = solver._qp_data   # the solver's bound call of the QP's compiled evaluation

    def qp_data(w_bar, P):
        out = native(w_bar, P)
        Hx, q, Ax, g = (np.ravel(v) for v in out)
        lin = np.concatenate([g, w_bar[o.bound_idx]])
        last[0] = (Hx.copy(), q.copy(), Ax.copy(), lb - lin, ub - lin, w_bar.copy())
        return out

    def solved(fn):
        """The solver's entry (solve, or feedback after a prepare): its QP is the last one linearised."""
        def inner(*a, **k):
            depth[0] += 1
            try:
                return fn(*a, **k)
            finally:
                depth[0] -= 1
                if depth[0] == 0:
                    Hx, q, Ax, lo, hi, w = last[0]
                    lo, hi = lo.copy(), hi.copy()
                    lo[:NZ] = hi[:NZ] = mpc.z_now - w[o.iz[0]]   # z_0 - z_init = 0 at the measured state
                    rec.append((Hx, q, Ax, lo, hi, w))
        return inner

    for name in ("solve", "feedback"):
        if hasattr(solver, name):
            setattr(solver, name, solved(getattr(solver, name)))
    solver._qp_data = qp_data   # this run's solver only (the OCP itself is cached and shared)
    run_mission(params, course, settings, mpc=mpc)
    rec = rec[::args.every]
    return {"ocp": o, **{k: np.array([r[i] for r in rec]) for i, k in enumerate(("Hx", "q", "Ax", "lo", "hi", "w"))}}


def parse(spec: str) -> tuple[str, str, dict]:
    name, _, rest = spec.partition(":")
    opts: dict = {}
    for kv in filter(None, rest.split(",")):
        k, _, v = kv.partition("=")
        try:
            opts[k] = int(v) if v.isdigit() else float(v)
        except ValueError:
            opts[k] = {"true": True, "false": False}.get(v.lower(), v)
    return spec, name, opts


def default_specs() -> list[str]:
    have = available_qp_solvers()
    eps = settings.osqp_eps
    hp = f"hpipm:mode={settings.hpipm_mode},eps={settings.hpipm_eps:g}"
    specs = [f"osqp:eps={eps:g}", "osqp:eps=1e-5", f"{hp},hot_start=true", hp, "hpipm:mode=speed_abs,eps=1e-6",
             "daqp", "qpoases", "piqp", "proxqp"]
    return [s for s in specs if s.split(":")[0] in have]


def run_sequence(data: dict, structure: OCPStructure, name: str, opts: dict):
    o = data["ocp"]
    n, m = o.nw, data["lo"].shape[1]
    Hp, Ap = _csc(o.H_sp, n, n), _csc(o.A_sp, m, n)
    Hp.data, Ap.data = data["Hx"][0].copy(), data["Ax"][0].copy()
    qp = make_qp(name, **opts)
    qp.setup(Hp, data["q"][0], Ap, data["lo"][0], data["hi"][0], structure)
    out = []
    for i in range(len(data["q"])):
        t0 = time.perf_counter()
        qp.update(Px=data["Hx"][i], Ax=data["Ax"][i], q=data["q"][i], l=data["lo"][i], u=data["hi"][i])
        t1 = time.perf_counter()
        r = qp.solve()
        t2 = time.perf_counter()
        out.append((t1 - t0, t2 - t1, r))
    return out


def objective(data, i, Hp, x):
    Hp.data = data["Hx"][i]
    return float(0.5 * x @ (Hp @ x) + 0.5 * x @ (Hp.T @ x) - 0.5 * x @ (Hp.diagonal() * x) + data["q"][i] @ x)


print(f"HPIPM on {hpipm_blasfeo()}", flush=True)
courses = {}
for c in args.courses:
    t0 = time.perf_counter()
    courses[c] = record(c)
    print(f"recorded {c}: {len(courses[c]['q'])} QPs in {time.perf_counter() - t0:.1f} s", flush=True)
o = next(iter(courses.values()))["ocp"]
structure = OCPStructure.from_ocp(o)
ia0, iz0 = o.ia[0], o.iz[0]
# Reference and the activity of each step's inequality rows (bounds and rates of the inputs, coupling).
ineq_rows = np.concatenate(structure.stage_rows)
input_bound_rows = structure.bound_rows[np.isin(structure.bound_var, o.ia_all)]
check_rows = np.r_[ineq_rows, input_bound_rows]
refs, active, jref = {}, {}, {}
t0 = time.perf_counter()
for c, data in courses.items():
    res = run_sequence(data, structure, "clarabel", {"eps": 1e-10})
    X = np.array([r.x for _, _, r in res])
    assert all(r.ok for _, _, r in res), "the reference failed"
    refs[c] = X
    n = o.nw
    Hp, Ap = _csc(o.H_sp, n, n), _csc(o.A_sp, data["lo"].shape[1], n)
    act = []
    for i, x in enumerate(X):
        Ap.data = data["Ax"][i]
        ax = (Ap @ x)[check_rows]
        lo, hi = data["lo"][i][check_rows], data["hi"][i][check_rows]
        scale = 1.0 + np.abs(ax)
        act.append(bool(np.any((np.abs(ax - lo) < 1e-6 * scale) | (np.abs(hi - ax) < 1e-6 * scale))))
    active[c] = np.array(act)
    jref[c] = np.array([objective(data, i, Hp, x) for i, x in enumerate(X)])
n_steps = sum(len(a) for a in active.values())
n_act = sum(int(a.sum()) for a in active.values())
print(f"reference: clarabel at 1e-10 ({time.perf_counter() - t0:.1f} s); {n_steps} QPs of {o.nw} variables and "
      f"{len(structure.bound_rows) + len(o.lbg)} rows, {n_act} with an input bound, rate or coupling active\n",
      flush=True)

rows = []
for spec, name, opts in map(parse, args.qp or default_specs()):
    prep, fb, its, viol, dx, dj, fails, act_all = [], [], [], [], [], [], 0, []
    for c, data in courses.items():
        n = o.nw
        Hp = _csc(o.H_sp, n, n)
        runs = [run_sequence(data, structure, name, opts) for _ in range(args.repeats)]
        prep.append(np.median([[t[0] for t in r] for r in runs], axis=0))
        fb.append(np.median([[t[1] for t in r] for r in runs], axis=0))
        for i, (_, _, r) in enumerate(runs[0]):
            act_all.append(active[c][i])
            if not r.ok:
                fails += 1
                its.append(r.iterations)
                viol.append(np.nan)
                dx.append(np.nan)
                dj.append(np.nan)
                continue
            w = data["w"][i]
            a0 = w[ia0] + r.x[ia0]
            a_prev = w[iz0][NX:] + data["lo"][i][structure.init_rows][NX:]
            v = input_violations(a0, a_prev, settings, params)
            viol.append(max(v[k] for k in HARD_CONSTRAINTS))
            dx.append(float(np.max(np.abs(r.x - refs[c][i]))))
            j = objective(data, i, Hp, r.x)
            dj.append(abs(j - jref[c][i]) / (1.0 + abs(jref[c][i])))
            its.append(r.iterations)
    P, F = 1e3 * np.concatenate(prep), 1e3 * np.concatenate(fb)
    rows.append(dict(spec=spec, prep=P, fb=F, its=np.array(its), viol=np.array(viol), dx=np.array(dx),
                     dj=np.array(dj), fails=fails, act=np.array(act_all)))
    print(f"  {spec}: done", flush=True)


def q(x, p):
    return float(np.percentile(x, p))


print()
W = max(16, *(len(r["spec"]) for r in rows))
head = (f"{'solver':{W}s} {'prep':>6s} | {'feedback median':>15s} {'p95':>6s} {'p99':>6s} {'max':>6s} | "
        f"{'total p99':>9s} | {'iter med/max':>12s} | {'viol':>7s} {'dx':>7s} {'dJ':>7s} {'fail':>4s}")
print(head)
print("-" * len(head))
for r in rows:
    tot = r["prep"] + r["fb"]
    ok = ~np.isnan(r["viol"])
    print(f"{r['spec']:{W}s} {np.median(r['prep']):6.3f} | {np.median(r['fb']):15.3f} {q(r['fb'], 95):6.3f} "
          f"{q(r['fb'], 99):6.3f} {r['fb'].max():6.3f} | {q(tot, 99):9.3f} | "
          f"{int(np.median(r['its'])):5d} /{int(r['its'].max()):5d} | {np.max(r['viol'][ok], initial=0):7.1e} "
          f"{np.max(r['dx'][ok], initial=0):7.1e} {np.max(r['dj'][ok], initial=0):7.1e} {r['fails']:4d}")
print()
head2 = (f"{'solver':{W}s} | {'inactive: fb med':>16s} {'p99':>6s} {'iter med/max':>12s} {'dx':>7s} | "
         f"{'active: fb med':>14s} {'p99':>6s} {'iter med/max':>12s} {'dx':>7s}")
print(head2)
print("-" * len(head2))
for r in rows:
    parts = []
    for sel in (~r["act"], r["act"]):
        if not sel.any():
            parts.append(f"{'-':>16s} {'':6s} {'':12s} {'':7s}")
            continue
        fb, it, d = r["fb"][sel], r["its"][sel], r["dx"][sel]
        d = d[~np.isnan(d)]
        parts.append(f"{np.median(fb):16.3f} {q(fb, 99):6.3f} {int(np.median(it)):5d} /{int(it.max()):5d} "
                     f"{np.max(d, initial=0):7.1e}")
    print(f"{r['spec']:{W}s} | {parts[0]} | {parts[1].replace(' ' * 2, '', 1)}")
print(f"\n{n_steps} QPs ({', '.join(f'{c} {len(a)}' for c, a in active.items())}), {n_act} active; times in ms, "
      f"per-step medians of {args.repeats} runs; prep = update(Px, Ax, q, l, u), feedback = solve()")
print("viol: first input's worst bound/rate violation; dx: max |x - x_ref|; dJ: max |J - J_ref| / (1 + |J_ref|)")
