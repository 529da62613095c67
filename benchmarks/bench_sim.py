"""Benchmark: a 60 s simulation at 0.01 s (6,000 RK4 steps), the paper's Fig. 7 run.

Prints medians over repeated runs after the first call, the one-off compile time
(measured in a fresh cache folder), and scipy's solve_ivp on the same run for
comparison (RK45 at rtol = 1e-3 and 1e-8, atol = rtol / 1000, right-hand side
from the same CasADi Function).
"""
import os
import tempfile
import time

import numpy as np

os.environ["KBCTRL_CACHE"] = tempfile.mkdtemp(prefix="kbctrl-bench-")

from scipy.integrate import solve_ivp  # noqa: E402

from kbctrl.model import codegen  # noqa: E402
from kbctrl.model.params import load_params  # noqa: E402
from kbctrl.sim.simulator import Schedule, Simulator  # noqa: E402

from _timing import median_ms, no_options  # noqa: E402

no_options(__doc__)

params = load_params()
schedule = Schedule((0.0, 10.0), ((2.0, 0.04, 0.0), (2.0, 0.04, 0.5134)))


t0 = time.perf_counter()
sim = Simulator(params)
setup_s = time.perf_counter() - t0
print(f"first Simulator (generate C + gcc, empty cache): {setup_s:.2f} s; gcc per library: "
      + ", ".join(f"{k} {v:.2f} s" for k, v in codegen.compile_seconds.items()))
t0 = time.perf_counter()
Simulator(params.replace(c_t=0.45))
print(f"second Simulator, other parameters (cache hit, no compile): {1e3 * (time.perf_counter() - t0):.1f} ms")

a = schedule.sample(np.arange(6000) * 0.01)
print(f"RK4 6000 steps (Simulator.advance, compiled chunks):  median "
      f"{median_ms(lambda: sim.advance(np.zeros(6), a)):7.2f} ms")
print(f"full run incl. fin forces, power, energy (Simulator.run): median "
      f"{median_ms(lambda: sim.run(np.zeros(6), schedule, 60.0)):7.2f} ms")

os.environ["KBCTRL_NO_COMPILE"] = "1"
from kbctrl.model.dynamics import build_model, param_vector  # noqa: E402
from kbctrl.model.integrators import rk4_step  # noqa: E402

vm = rk4_step(build_model(), 0.01).mapaccum(6000)
p = param_vector(params)
print(f"RK4 6000 steps in CasADi's VM (mapaccum, no C):       median "
      f"{median_ms(lambda: vm(np.zeros(6), a.T, p, np.zeros(2)), 10):7.2f} ms")

dyn = build_model().dynamics


def scipy_run(rtol):
    def rhs(t, s):
        return np.asarray(dyn(s, schedule.sample(np.array([t]))[0], p, np.zeros(2))).ravel()
    return solve_ivp(rhs, (0.0, 60.0), np.zeros(6), rtol=rtol, atol=rtol * 1e-3, t_eval=np.arange(6001) * 0.01)


for rtol in (1e-3, 1e-8):
    sol = scipy_run(rtol)
    ref = sim.run(np.zeros(6), schedule, 60.0).states
    err = np.abs(sol.y.T - ref).max()
    print(f"scipy solve_ivp RK45 rtol={rtol:g}: median {median_ms(lambda rtol=rtol: scipy_run(rtol), 5):7.1f} ms "
          f"({sol.nfev} RHS calls, max |difference| to RK4 {err:.1e})")
