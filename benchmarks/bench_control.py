"""Benchmark: linearisation, LQR/PID design and closed-loop nonlinear steps at cruise (2 Hz, x_br0 = 13.3 % L_fin),
on the paper and the coupled fidelity.

Prints medians over repeated calls after a first (warm-up, compile) call. The
closed-loop step is 100 s of simulation at 0.01 s with the controller sampled
at 0.05 s (2,000 controller calls, 10,000 RK4 steps).
"""
import math

from kbctrl.analysis import loops as analysis
from kbctrl.design import lqr, pid
from kbctrl.design.linearize import linearize, trim_straight
from kbctrl.model.params import load_params

from _timing import median_ms as _median_ms  # noqa: E402
from _timing import no_options  # noqa: E402

no_options(__doc__)

REPEATS = 7


def median_ms(fn, repeats=REPEATS):
    return _median_ms(fn, repeats)


params = load_params()
x_br0 = analysis.DEFAULT_XBR_FRAC * params.l_fin_m


def bench(fid):
    lqr_cfg, pid_cfg = lqr.load_lqr_config(fidelity=fid), pid.load_pid_config(fidelity=fid)
    damping = dict(damping=lqr_cfg.damping, amplitude_frac=lqr_cfg.amplitude_frac)
    print(f"--- {fid} fidelity (design damping: {lqr_cfg.damping})")
    trim = trim_straight(params, 2.0, x_br0, fid)
    lin = linearize(params, trim, fid, **damping)
    print(f"trim_straight (Newton on the surge balance):           median "
          f"{median_ms(lambda: trim_straight(params, 2.0, x_br0, fid)):8.2f} ms")
    print(f"linearize (exact Jacobians + stated damping):         median "
          f"{median_ms(lambda: linearize(params, trim, fid, **damping)):8.2f} ms")
    print(f"design_lqr (control.lqr on the augmented model):      median "
          f"{median_ms(lambda: lqr.design_lqr(lin, lqr_cfg.q, lqr_cfg.r)):8.2f} ms")
    print(f"schedule_lqr (7 trims, linearisations and designs):   median "
          f"{median_ms(lambda: lqr.schedule_lqr(params, lqr_cfg, x_br0)):8.2f} ms")
    print(f"pid.tune (loop shaping, both loops, stability check): median "
          f"{median_ms(lambda: pid.tune(lin, pid_cfg)):8.2f} ms")
    print(f"schedule_pid (7 trims, linearisations and tunings):   median "
          f"{median_ms(lambda: pid.schedule_pid(params, pid_cfg, x_br0)):8.2f} ms")
    setups = {"lqr": analysis.setup_lqr(params, lqr_cfg, 2.0, x_br0),
              "pid": analysis.setup_pid(params, pid_cfg, 2.0, x_br0),
              "pid scheduled": analysis.setup_pid(params, pid_cfg, 2.0, x_br0, scheduled=True)}
    for kind, su in setups.items():
        ms = median_ms(lambda su=su: analysis.step_run(params, su, "heading", math.radians(30), 100.0))
        print(f"{kind:13s} 30 deg heading step, 100 s, lin + nonlin: median {ms:8.2f} ms")
    for kind, cfg in (("LQR", lqr_cfg), ("PID", pid_cfg)):
        su = setups[kind.lower()]
        ms = median_ms(lambda su=su, cfg=cfg: analysis.analyse(params, su, envelope_cfg=cfg), repeats=3)
        print(f"analyse ({kind}: loops, both steps, envelope of 7):      median {ms:8.2f} ms")


for fid in ("paper", "coupled"):
    bench(fid)
