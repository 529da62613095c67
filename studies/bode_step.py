"""Bode and step analyses of the LQR and PID designs at cruise, and where the linear design stops predicting.

Case: straight swimming at f0 = 2 Hz with the trailing segment at x_br0 = 13.3 %
of L_fin (two ray gaps, near the yaw-authority optimum). Both controllers are
designed on the linear model (exact Jacobians plus the describing-function
damping of configs/*.yaml), analysed in the frequency domain, and stepped on
the linear closed loop and on the nonlinear vessel. Then heading and surge
steps of growing size show where the two part ways. Figures go to
studies/out/bode_step/.
"""
from pathlib import Path

import numpy as np

from kbctrl import analysis, lqr, pid
from kbctrl.analysis_plots import plot_bode, plot_envelope, plot_steps, plot_sweep
from kbctrl.params import load_params

OUT = Path(__file__).resolve().parent / "out" / "bode_step"
F0_HZ = 2.0
params = load_params()
x_br0 = analysis.DEFAULT_XBR_FRAC * params.l_fin_m
lqr_cfg = lqr.load_lqr_config()
pid_cfg = pid.load_pid_config()

# --- The two designs at cruise ---------------------------------------------------------
setups = {"LQR": analysis.setup_lqr(params, lqr_cfg, F0_HZ, x_br0),
          "PID": analysis.setup_pid(params, pid_cfg, F0_HZ, x_br0)}
results = {name: analysis.analyse(params, su, envelope_cfg=cfg)
           for (name, su), cfg in zip(setups.items(), (lqr_cfg, pid_cfg))}
lin = setups["LQR"].lin
print(f"Trim: f0 = {F0_HZ:g} Hz, x_br0 = {x_br0 * 1000:.1f} mm, u0 = {lin.trim.u0_m_s:.4f} m/s; "
      f"design damping (describing function at {lin.damping.amplitude_frac:g} x the full turn): "
      f"d_v = {lin.damping.sway_1_s:.4f} 1/s, d_r = {lin.damping.yaw_1_s:.4f} 1/s")
print(f"{'':5s} {'loop':8s} {'GM [dB]':>8s} {'PM [deg]':>9s} {'wc [rad/s]':>11s} | step: {'rise':>6s} {'OS %':>6s} "
      f"{'settle':>7s} (nonlinear)  {'rise':>6s} {'OS %':>6s} {'settle':>7s} (linear)")
for name, res in results.items():
    for loop in ("heading", "surge"):
        m, st = res.loops[loop].margins, res.steps[loop]
        f = analysis.fmt
        print(f"{name:5s} {loop:8s} {f(m['gm_db'], '8.1f'):>8s} {m['pm_deg']:9.1f} {m['wc_rad_s']:11.3f} | "
              f"{f(st.nonlinear['rise_s'], '6.1f'):>12s} {st.nonlinear['overshoot_pct']:6.1f} "
              f"{f(st.nonlinear['settling_s'], '7.1f'):>7s}              {f(st.linear['rise_s'], '6.1f'):>6s} "
              f"{st.linear['overshoot_pct']:6.1f} {f(st.linear['settling_s'], '7.1f'):>7s}")

plot_bode([r.loops for r in results.values()], list(results), OUT / "bode.png",
          title=f"Loops broken at each actuator, f0 = {F0_HZ:g} Hz, x_br0 = {x_br0 * 1000:.1f} mm; design damping: "
                f"describing function at {lin.damping.amplitude_frac:g} x full turn")
plot_steps([r.steps for r in results.values()], list(results), OUT / "steps.png",
           title="30 deg heading and 0.05 m/s surge steps: linear closed loop (dashed) and nonlinear vessel (solid)")
plot_envelope(results["LQR"].envelope, OUT / "envelope_lqr.png", title="LQR: scheduled designs over the envelope")
plot_envelope(results["PID"].envelope, OUT / "envelope_pid.png",
              title=f"PID: gains tuned at {F0_HZ:g} Hz, held over the envelope")

print("\nMargins over the envelope (LQR scheduled at each f0; PID tuned at 2 Hz and held):")
print(f"{'f0 [Hz]':>8s} {'LQR PM hdg':>11s} {'LQR PM srg':>11s} {'LQR pole':>9s} | {'PID PM hdg':>11s} {'PID PM srg':>11s} {'PID pole':>9s}")
for a, b in zip(results["LQR"].envelope, results["PID"].envelope):
    print(f"{a['f0_hz']:8.2f} {a['heading']['pm_deg']:11.1f} {a['surge']['pm_deg']:11.1f} {a['max_real_pole']:9.4f} | "
          f"{b['heading']['pm_deg']:11.1f} {b['surge']['pm_deg']:11.1f} {b['max_real_pole']:9.4f}")

# --- Where the linear design stops predicting the vessel --------------------------------
heading_deg = [2, 5, 10, 20, 30, 45, 60, 90, 120, 150]
surge_m_s = [0.005, 0.01, 0.02, 0.05, 0.08, -0.05, -0.1]
sweeps_h = {name: analysis.step_sweep(params, su, "heading", np.radians(heading_deg), 120.0)
            for name, su in setups.items()}
sweeps_s = {name: analysis.step_sweep(params, su, "surge", surge_m_s, 30.0) for name, su in setups.items()}
plot_sweep(sweeps_h, OUT / "sweep_heading.png", title="Heading steps: nonlinear vessel against the linear closed loop")
plot_sweep({k: sorted(v, key=lambda s: abs(s.amplitude)) for k, v in sweeps_s.items()}, OUT / "sweep_surge.png",
           title="Surge steps: nonlinear vessel against the linear closed loop")

print("\nHeading steps: prediction error max|nonlinear - linear| / step, overshoot (nonlinear / linear), saturation")
for name, steps in sweeps_h.items():
    for d, st in zip(heading_deg, steps):
        print(f"  {name} {d:4d} deg: error {100 * st.prediction_error:5.1f} %, overshoot "
              f"{st.nonlinear['overshoot_pct']:5.1f} / {st.linear['overshoot_pct']:5.1f} %, alpha at its limit "
              f"{100 * st.saturated_fraction:4.1f} % of the run")
print("Surge steps:")
for name, steps in sweeps_s.items():
    for st in steps:
        print(f"  {name} {st.amplitude:+.3f} m/s: error {100 * st.prediction_error:5.1f} %, overshoot "
              f"{st.nonlinear['overshoot_pct']:5.1f} / {st.linear['overshoot_pct']:5.1f} %, f at its limit "
              f"{100 * st.saturated_fraction:4.1f} % of the run")

# --- Verdict ----------------------------------------------------------------------------
TOL = 0.10
print(f"\nVerdict (the linear closed loop 'predicts' a step while it stays within {100 * TOL:.0f} % of the step):")
for name, steps in sweeps_h.items():
    good = [d for d, st in zip(heading_deg, steps) if st.prediction_error <= TOL]
    first_sat = next((d for d, st in zip(heading_deg, steps) if st.saturated_fraction > 0), None)
    worst = max(zip(heading_deg, steps), key=lambda p: p[1].prediction_error)
    r_amp = setups[name].lin.damping.r_amp_rad_s
    peak = [float(np.max(np.abs(st.sim.states[:, 5]))) / r_amp for st in steps]
    print(f"  {name} heading: predicted for steps {good} deg; alpha first saturates at {first_sat} deg; "
          f"worst {100 * worst[1].prediction_error:.0f} % at {worst[0]} deg "
          f"(overshoot {worst[1].nonlinear['overshoot_pct']:.0f} % on the vessel against {worst[1].linear['overshoot_pct']:.0f} % predicted)")
    print(f"      peak yaw rate / describing-function amplitude r_amp: {peak[0]:.2f} at {heading_deg[0]} deg, "
          f"{peak[heading_deg.index(30)]:.2f} at 30 deg, {peak[-1]:.2f} at {heading_deg[-1]} deg "
          "(below 1 the vessel has less yaw damping than the design model, above 1 more)")
for name, steps in sweeps_s.items():
    good = [st.amplitude for st in steps if st.prediction_error <= TOL]
    bad = [(st.amplitude, st.prediction_error) for st in steps if st.prediction_error > TOL]
    print(f"  {name} surge: predicted for steps {good} m/s; not for "
          + (", ".join(f"{a:+g} m/s ({100 * e:.0f} %)" for a, e in bad) or "none"))
for name, res in results.items():
    unstable = [r["f0_hz"] for r in res.envelope if r["max_real_pole"] >= 0]
    print(f"  {name} over the envelope: smallest heading PM {min(r['heading']['pm_deg'] for r in res.envelope):.1f} deg; "
          + (f"unstable at f0 = {unstable} Hz" if unstable else "stable at every f0"))
print(f"Figures in {OUT}")
