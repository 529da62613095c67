"""Bode and step analyses of the LQR and PID designs on both fidelities, over the envelope, and where
the linear design stops predicting.

Case: straight swimming at f0 = 2 Hz with the trailing segment at x_br0 = 13.3 %
of L_fin (two ray gaps, near the yaw-authority optimum), on the paper fidelity
and on the coupled one (directionally unstable at straight cruise). Both
controllers are designed on the linear model of configs/lqr.yaml and
configs/pid.yaml for that fidelity (paper: exact Jacobians plus the
describing-function damping; coupled: the exact Jacobians), analysed in the
frequency domain, and stepped on the linear closed loop and on the nonlinear
vessel of the same fidelity. Then the gain-scheduled designs over the envelope
f0 = 0.5-3 Hz (and the cruise designs held there), 30 deg heading steps of the
scheduled controllers at every scheduled f0, and heading and surge steps of
growing size that show where linear and nonlinear part ways. Figures go to
studies/out/bode_step/<fidelity>/.
"""
from pathlib import Path

import numpy as np

from kbctrl.analysis import loops as analysis
from kbctrl.design import lqr, pid
from kbctrl.model.params import load_params
from kbctrl.plots.analysis import plot_bode, plot_envelope, plot_steps, plot_sweep

OUT = Path(__file__).resolve().parent / "out" / "bode_step"
F0_HZ = 2.0
TOL = 0.10
params = load_params()
x_br0 = analysis.DEFAULT_XBR_FRAC * params.l_fin_m
f = analysis.fmt
verdicts = []


def run(fidelity: str) -> None:
    out = OUT / fidelity
    lqr_cfg = lqr.load_lqr_config(fidelity=fidelity)
    pid_cfg = pid.load_pid_config(fidelity=fidelity)
    print(f"\n=========== {fidelity} fidelity ===========")

    # --- The two designs at cruise -----------------------------------------------------
    setups = {"LQR": analysis.setup_lqr(params, lqr_cfg, F0_HZ, x_br0),
              "PID": analysis.setup_pid(params, pid_cfg, F0_HZ, x_br0)}
    results = {name: analysis.analyse(params, su, envelope_cfg=cfg)
               for (name, su), cfg in zip(setups.items(), (lqr_cfg, pid_cfg))}
    lin = setups["LQR"].lin
    d = lin.damping
    damping = ("none (exact Jacobian)" if d.method == "none" else
               f"describing function at {d.amplitude_frac:g} x the full turn: d_v = {d.sway_1_s:.4f} 1/s, "
               f"d_r = {d.yaw_1_s:.4f} 1/s")
    poles = ", ".join(f"{z.real:+.4f}" for z in lin.open_loop_poles if abs(z) > 1e-9)
    print(f"Trim: f0 = {F0_HZ:g} Hz, x_br0 = {x_br0 * 1000:.1f} mm, u0 = {lin.trim.u0_m_s:.4f} m/s; "
          f"open-loop poles (nonzero) {poles} 1/s; design damping {damping}")
    print(f"{'':5s} {'loop':8s} {'GM [dB]':>8s} {'PM [deg]':>9s} {'wc [rad/s]':>11s} | step: {'rise':>6s} {'OS %':>6s} "
          f"{'settle':>7s} (nonlinear)  {'rise':>6s} {'OS %':>6s} {'settle':>7s} (linear)")
    for name, res in results.items():
        for loop in ("heading", "surge"):
            m, st = res.loops[loop].margins, res.steps[loop]
            print(f"{name:5s} {loop:8s} {f(m['gm_db'], '8.1f'):>8s} {m['pm_deg']:9.1f} {m['wc_rad_s']:11.3f} | "
                  f"{f(st.nonlinear['rise_s'], '6.1f'):>12s} {st.nonlinear['overshoot_pct']:6.1f} "
                  f"{f(st.nonlinear['settling_s'], '7.1f'):>7s}              {f(st.linear['rise_s'], '6.1f'):>6s} "
                  f"{st.linear['overshoot_pct']:6.1f} {f(st.linear['settling_s'], '7.1f'):>7s}")
        exact = analysis.closed_loop_poles_exact(res.setup.lin, res.setup.law)
        print(f"{name:5s} slowest closed-loop pole {max(res.poles.real):.4f} 1/s (design model), "
              f"{max(exact.real):.4f} 1/s (exact A)")

    title = (f"Loops broken at each actuator, {fidelity} fidelity, f0 = {F0_HZ:g} Hz, x_br0 = {x_br0 * 1000:.1f} mm; "
             "design damping: "
             + ("none" if d.method == "none" else f"describing function at {d.amplitude_frac:g} x full turn"))
    plot_bode([r.loops for r in results.values()], list(results), out / "bode.png", title=title)
    plot_steps([r.steps for r in results.values()], list(results), out / "steps.png",
               title=f"30 deg heading and 0.05 m/s surge steps, {fidelity} fidelity: linear closed loop (dashed) "
                     "and nonlinear vessel (solid)")
    for name, res in results.items():
        plot_envelope(res.envelope, out / f"envelope_{name.lower()}.png", held_label=f"held at {F0_HZ:g} Hz",
                      title=f"{name}, {fidelity} fidelity: retuned at each f0 (solid) and the {F0_HZ:g} Hz design "
                            "held (dashed)")

    print(f"\nMargins over the envelope ({fidelity}): each design retuned at its f0 | the {F0_HZ:g} Hz design held")
    print(f"{'f0 [Hz]':>8s} {'LQR PM hdg':>11s} {'LQR PM srg':>11s} {'LQR pole':>9s} {'PID PM hdg':>11s} "
          f"{'PID PM srg':>11s} {'PID pole':>9s} | {'LQR PM hdg':>11s} {'LQR pole':>9s} {'PID PM hdg':>11s} "
          f"{'PID pole':>9s}")

    def pole(row):
        return max(row["max_real_pole"], row["max_real_pole_exact"])

    for a, b in zip(results["LQR"].envelope, results["PID"].envelope):
        print(f"{a['f0_hz']:8.2f} {a['heading']['pm_deg']:11.1f} {a['surge']['pm_deg']:11.1f} {pole(a):9.4f} "
              f"{b['heading']['pm_deg']:11.1f} {b['surge']['pm_deg']:11.1f} {pole(b):9.4f} | "
              f"{a['held']['heading']['pm_deg']:11.1f} {pole(a['held']):9.4f} {b['held']['heading']['pm_deg']:11.1f} "
              f"{pole(b['held']):9.4f}")
    print("(pole: the largest real part of the closed-loop poles on the design model and on the exact A, 1/s)")

    # --- The scheduled controllers stepped at every scheduled f0 -------------------------
    print(f"\n30 deg heading steps of the scheduled controllers on the nonlinear {fidelity} vessel, from each trim:")
    print(f"{'f0 [Hz]':>8s} {'run [s]':>8s} | {'LQR rise':>9s} {'OS %':>6s} {'settle':>7s} | "
          f"{'PID rise':>9s} {'OS %':>6s} {'settle':>7s}")
    sched = {"LQR": lambda f0: analysis.setup_lqr(params, lqr_cfg, f0, x_br0, scheduled=True),
             "PID": lambda f0: analysis.setup_pid(params, pid_cfg, f0, x_br0, scheduled=True)}
    settled_all = {name: True for name in sched}
    for f0 in lqr_cfg.schedule_f0_hz:
        t_end = 100.0 * max(1.0, F0_HZ / f0)
        cells = []
        for name, make in sched.items():
            m = analysis.step_run(params, make(f0), "heading", np.radians(30), t_end).nonlinear
            settled_all[name] &= m["settling_s"] is not None
            cells.append(f"{f(m['rise_s'], '9.1f'):>9s} {m['overshoot_pct']:6.1f} {f(m['settling_s'], '7.1f'):>7s}")
        print(f"{f0:8.2f} {t_end:8.0f} | " + " | ".join(cells))

    # --- Where the linear design stops predicting the vessel ----------------------------
    heading_deg = [2, 5, 10, 20, 30, 45, 60, 90, 120, 150]
    surge_m_s = [0.005, 0.01, 0.02, 0.05, 0.08, -0.05, -0.1]
    sweeps_h = {name: analysis.step_sweep(params, su, "heading", np.radians(heading_deg), 120.0)
                for name, su in setups.items()}
    sweeps_s = {name: analysis.step_sweep(params, su, "surge", surge_m_s, 30.0) for name, su in setups.items()}
    plot_sweep(sweeps_h, out / "sweep_heading.png",
               title=f"Heading steps, {fidelity} fidelity: nonlinear vessel against the linear closed loop")
    plot_sweep({k: sorted(v, key=lambda s: abs(s.amplitude)) for k, v in sweeps_s.items()}, out / "sweep_surge.png",
               title=f"Surge steps, {fidelity} fidelity: nonlinear vessel against the linear closed loop")

    print("\nHeading steps: prediction error max|nonlinear - linear| / step, overshoot (nonlinear / linear), "
          "saturation")
    for name, steps in sweeps_h.items():
        for deg, st in zip(heading_deg, steps):
            print(f"  {name} {deg:4d} deg: error {100 * st.prediction_error:5.1f} %, overshoot "
                  f"{st.nonlinear['overshoot_pct']:5.1f} / {st.linear['overshoot_pct']:5.1f} %, alpha at its limit "
                  f"{100 * st.saturated_fraction:4.1f} % of the run")
    print("Surge steps:")
    for name, steps in sweeps_s.items():
        for st in steps:
            print(f"  {name} {st.amplitude:+.3f} m/s: error {100 * st.prediction_error:5.1f} %, overshoot "
                  f"{st.nonlinear['overshoot_pct']:5.1f} / {st.linear['overshoot_pct']:5.1f} %, f at its limit "
                  f"{100 * st.saturated_fraction:4.1f} % of the run")

    # --- Verdict ------------------------------------------------------------------------
    lines = [f"{fidelity} fidelity (the linear closed loop 'predicts' a step while it stays within "
             f"{100 * TOL:.0f} % of the step):"]
    for name, steps in sweeps_h.items():
        good = [deg for deg, st in zip(heading_deg, steps) if st.prediction_error <= TOL]
        first_sat = next((deg for deg, st in zip(heading_deg, steps) if st.saturated_fraction > 0), None)
        worst = max(zip(heading_deg, steps), key=lambda p: p[1].prediction_error)
        lines.append(f"  {name} heading: predicted for steps {good} deg; alpha first saturates at {first_sat} deg; "
                     f"worst {100 * worst[1].prediction_error:.0f} % at {worst[0]} deg (overshoot "
                     f"{worst[1].nonlinear['overshoot_pct']:.0f} % on the vessel against "
                     f"{worst[1].linear['overshoot_pct']:.0f} % predicted)")
        r_amp = setups[name].lin.damping.r_amp_rad_s
        if r_amp > 0:
            peak = [float(np.max(np.abs(st.sim.states[:, 5]))) / r_amp for st in steps]
            lines.append(f"      peak yaw rate / describing-function amplitude r_amp: {peak[0]:.2f} "
                         f"at {heading_deg[0]} deg, {peak[heading_deg.index(30)]:.2f} at 30 deg, "
                         f"{peak[-1]:.2f} at {heading_deg[-1]} deg "
                         "(below 1 the vessel has less yaw damping than the design model, above 1 more)")
    for name, steps in sweeps_s.items():
        good = [st.amplitude for st in steps if st.prediction_error <= TOL]
        bad = [(st.amplitude, st.prediction_error) for st in steps if st.prediction_error > TOL]
        lines.append(f"  {name} surge: predicted for steps {good} m/s; not for "
                     + (", ".join(f"{a:+g} m/s ({100 * e:.0f} %)" for a, e in bad) or "none"))
    for name, res in results.items():
        env = res.envelope
        unstable = [r["f0_hz"] for r in env if max(r["max_real_pole"], r["max_real_pole_exact"]) >= 0]
        held_unstable = [r["f0_hz"] for r in env
                         if max(r["held"]["max_real_pole"], r["held"]["max_real_pole_exact"]) >= 0]
        lines.append(f"  {name} over the envelope, retuned at each f0: smallest heading PM "
                     f"{min(r['heading']['pm_deg'] for r in env):.1f} deg; "
                     + (f"unstable at f0 = {unstable} Hz" if unstable else "stable at every f0")
                     + ("; every scheduled 30 deg step settles" if settled_all[name] else
                        "; NOT every scheduled 30 deg step settles")
                     + f". Held at {F0_HZ:g} Hz: smallest heading PM "
                     f"{min(r['held']['heading']['pm_deg'] for r in env):.1f} deg, "
                     + (f"unstable at f0 = {held_unstable} Hz" if held_unstable else "stable at every f0"))
    verdicts.extend(lines)
    print(f"Figures in {out}")


for fid in ("paper", "coupled"):
    run(fid)
print("\nVerdict")
print("\n".join(verdicts))
