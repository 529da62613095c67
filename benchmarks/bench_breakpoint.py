"""Benchmark: the Fig. 6 map at 200 x 100 points, and one breaking-point optimisation.

The map is one vectorised CasADi call (the model's yaw moment under
Function.map over 20,000 (x_br, theta_end) points, CasADi's virtual machine).
An optimisation is the whole of ``optimise_breakpoint``: the bracketing grid,
the NLP (IPOPT) and the best ray. Solvers are cached, so the first call (which
builds them) is reported apart and the medians are over repeats after it.
Targets (issue 3): map < 0.2 s, one optimisation < 50 ms.
"""
import math
import statistics
import time

import numpy as np

from kbctrl.breakpoint.optimise import optimise_breakpoint, yaw_moment_map
from kbctrl.model.params import load_params

from _timing import no_options  # noqa: E402

no_options(__doc__)

params = load_params()
x_br = np.linspace(0.0, params.l_fin_m, 200)
theta_end = np.radians(np.linspace(5.0, 60.0, 100))


def timed(fn, repeats):
    t0 = time.perf_counter()
    fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * first, 1e3 * statistics.median(times), 1e3 * min(times)


def report(label, fn, repeats):
    first, median, best = timed(fn, repeats)
    print(f"{label:58s} median {median:7.2f} ms  (min {best:6.2f} ms; first call {first:7.1f} ms, {repeats} repeats)")


report("Fig. 6 map, 200 x 100 points, one Function.map call", lambda: yaw_moment_map(params, x_br, theta_end, 2.0), 20)
th = math.radians(40)
report("optimise: yaw-moment, hover, theta_end = 40 deg", lambda: optimise_breakpoint(params, th, 2.0), 50)
report("optimise: yaw-moment, cruise, theta_end = 40 deg",
       lambda: optimise_breakpoint(params, th, 2.0, flow="cruise"), 50)
report("optimise: turn-radius (steady-turn NLP), theta_end = 40 deg",
       lambda: optimise_breakpoint(params, th, 2.0, "turn-radius"), 30)
report("optimise: yaw-rate (steady-turn NLP), theta_end = 40 deg",
       lambda: optimise_breakpoint(params, th, 2.0, "yaw-rate"), 30)
