"""Benchmark: identification of C_t, C_D,surge, C_dc and l_te from three 240 s logs, in both fidelities.

The true vessel differs from the shipped config by -15 % (C_t), +20 % (C_D,surge), +15 %
(C_dc) and +20 % (l_te). Each fit log is the simulator's run (RK4 at 0.01 s) of its own
excitation schedule, sampled at 10 Hz with 1 cm position and 0.5 deg heading noise; the
fit starts from the shipped config. Prints each coefficient's truth, estimate, error and
95 % interval, the validation fit 10 s ahead on two further logs (with the shipped and the
true vessel for reference), and the wall time: the first fit in an empty compile cache
(C code generation and gcc included), then the median of repeated fits. Then the case the
data cannot resolve: the mass with both added masses.
"""
import os
import statistics
import tempfile
import time

os.environ["KBCTRL_CACHE"] = tempfile.mkdtemp(prefix="kbctrl-bench-")

from kbctrl.identify import (  # noqa: E402
    excitation_schedule,
    fit_logs,
    simulate_log,
    validate_prediction,
)
from kbctrl.model.params import load_params  # noqa: E402

from _timing import no_options  # noqa: E402

no_options(__doc__)

KEYS = ("c_t", "c_d_surge", "c_dc", "l_te")
FIELD = {"c_t": "c_t", "c_d_surge": "c_d_surge", "c_dc": "c_dc", "l_te": "l_te_m", "mass": "m_kg",
         "a_surge": "a_surge", "a_sway": "a_sway"}
DURATION_S = 240.0

shipped = load_params()
truth = shipped.replace(c_t=0.85 * shipped.c_t, c_d_surge=1.20 * shipped.c_d_surge, c_dc=1.15 * shipped.c_dc,
                        l_te_m=1.20 * shipped.l_te_m)


def logs(fidelity: str, seeds, name: str):
    return [simulate_log(truth, excitation_schedule(truth, DURATION_S, seed=s), DURATION_S, fidelity, seed=1000 + s,
                         name=f"{name}{s}") for s in seeds]


def fit_percent_text(v: dict) -> str:
    fp = v["fit_percent"]
    return f"x {fp['x']:5.1f} %, y {fp['y']:5.1f} %, psi {fp['psi']:5.1f} %"


for fidelity, repeats in (("paper", 3), ("coupled", 2)):
    fit_logs_, check_logs = logs(fidelity, (0, 1, 2), "fit"), logs(fidelity, (10, 11), "check")
    t0 = time.perf_counter()
    res = fit_logs(shipped, KEYS, fit_logs_, fidelity)
    first_s = time.perf_counter() - t0
    walls = [fit_logs(shipped, KEYS, fit_logs_, fidelity).wall_s for _ in range(repeats)]
    print(f"\n{fidelity} fidelity: 3 logs x {DURATION_S:.0f} s at 10 Hz, 1 cm / 0.5 deg noise; "
          f"{res.iterations} iterations, {'converged' if res.converged else 'NOT converged'}")
    print(f"  {'key':<10} {'shipped':>8} {'truth':>8} {'fitted':>8} {'error':>8} {'std':>7} "
          f"{'95 % interval':>20}  holds truth")
    for k in KEYS:
        true, value = getattr(truth, FIELD[k]), res.values[k]
        lo, hi = res.ci95[k]
        print(f"  {k:<10} {res.initial[k]:8.4f} {true:8.4f} {value:8.4f} {100 * (value / true - 1):+7.2f}% "
              f"{100 * res.std[k] / value:6.2f}% [{lo:8.4f}, {hi:8.4f}]  {'yes' if lo <= true <= hi else 'NO'}")
    print(f"  identifiable: {res.identifiable}; singular values {', '.join(f'{s:.3g}' for s in res.singular_values)}")
    print(f"  residual RMS: x {100 * res.residual_rms['x_m']:.2f} cm, y {100 * res.residual_rms['y_m']:.2f} cm, "
          f"psi {res.residual_rms['psi_deg']:.3f} deg")
    noise = {"x": res.noise["x_m"], "y": res.noise["y_m"], "psi": res.noise["psi_deg"] * 3.141592653589793 / 180}
    for label, vessel in (("fitted", res.params), ("shipped", shipped), ("true", truth)):
        v = validate_prediction(vessel, check_logs, fidelity, horizon_s=10.0, noise=noise)
        print(f"  validation 10 s ahead on 2 further logs, {label:>7} vessel: {fit_percent_text(v)}")
    print(f"  wall: first fit {first_s:.1f} s (empty compile cache, code generation and gcc included); "
          f"then median {statistics.median(walls):.1f} s over {repeats} fits")

print("\nmass with both added masses (paper fidelity, the same three logs):")
mass_truth = shipped.replace(m_kg=2.9, a_sway=1.2)
mass_logs = [simulate_log(mass_truth, excitation_schedule(mass_truth, DURATION_S, seed=s), DURATION_S, "paper",
                          seed=1000 + s, name=f"fit{s}") for s in (0, 1, 2)]
res = fit_logs(shipped, ("mass", "a_surge", "a_sway"), mass_logs, "paper")
print(f"  identifiable: {res.identifiable}; singular values {', '.join(f'{s:.3g}' for s in res.singular_values)}")
for d in res.unidentifiable:
    print(f"  {d.kind}: {d.text}")
v = res.values
for label, a in (("m (1 + a_surge)", "a_surge"), ("m (1 + a_sway)", "a_sway")):
    true = mass_truth.m_kg * (1 + getattr(mass_truth, a))
    print(f"  {label}: fitted {v['mass'] * (1 + v[a]):.4f} kg, true {true:.4f} kg")
