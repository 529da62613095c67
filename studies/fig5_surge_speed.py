"""Paper Fig. 5: steady surge speed against wave speed, both in L_fin/s, for lambda = 0.15 and 0.30 m.

For each wavelength the wave frequency runs over the paper's tested range
(0.5 to 3 Hz). The steady speed comes from the steady-state solver and, as a
check, from a 60 s simulation from rest. With quadratic thrust and quadratic
drag the ratio u / V_wave is the same at every speed: the points fall on one
line through the origin, whose slope q / (1 + q) depends only on the areas and
coefficients. The paper's own simulation (blue dots) is such a line; its
experiments fall below it beyond about 1.25 L_fin/s, where the measured thrust
coefficient drops.
"""
import numpy as np

from kbctrl.io import write_csv
from kbctrl.model.params import load_params
from kbctrl.plots.common import save, subplots
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import steady_state

from _common import out_dir

out = out_dir("fig5")
base = load_params()
f_hz = np.arange(0.5, 3.01, 0.25)
rows = {"wavelength_m": [], "f_hz": [], "v_wave_lfin_s": [], "u_steady_lfin_s": [], "u_sim60_lfin_s": []}
fig, ax = subplots(figsize=(6.5, 5))
for lam, marker in [(0.15, "o"), (0.30, "s")]:
    params = base.replace(wavelength_m=lam)
    sim = Simulator(params)
    v_wave, u_ss, u_sim = [], [], []
    for f in f_hz:
        a = (f, 0.0, 0.0)
        u_ss.append(steady_state(params, a).u)
        u_sim.append(sim.run(np.zeros(6), Schedule.constant(a), 60.0).states[-1, 3])
        v_wave.append(f * lam)
    v_wave, u_ss, u_sim = (np.asarray(x) / base.l_fin_m for x in (v_wave, u_ss, u_sim))
    ax.plot(v_wave, u_ss, marker=marker, ls="-", label=f"steady state, lambda = {lam:.2f} m")
    ax.plot(v_wave, u_sim, marker="x", ls="none", color="k", ms=5,
            label="60 s simulation from rest" if lam == 0.30 else None)
    for key, vals in zip(("wavelength_m", "f_hz", "v_wave_lfin_s", "u_steady_lfin_s", "u_sim60_lfin_s"),
                         (np.full_like(f_hz, lam), f_hz, v_wave, u_ss, u_sim)):
        rows[key].extend(vals)
    print(f"lambda = {lam:.2f} m: V_wave {v_wave[0]:.2f}-{v_wave[-1]:.2f} L_fin/s -> steady u "
          f"{u_ss[0]:.3f}-{u_ss[-1]:.3f} L_fin/s; u/V_wave = {np.mean(u_ss / v_wave):.4f} "
          f"(spread {np.ptp(u_ss / v_wave):.1e}); 60 s run within {np.max(np.abs(u_sim - u_ss) / u_ss):.1e} of steady")
lim = max(rows["v_wave_lfin_s"]) * 1.05
ax.plot([0, lim], [0, lim], color="0.6", ls=":", label="u = V_wave")
ax.set_xlabel("wave speed V_wave = f lambda [L_fin/s]")
ax.set_ylabel("steady surge speed u [L_fin/s]")
ax.set_title("Fig. 5: steady surge speed (paper fidelity, f = 0.5-3 Hz)")
ax.legend(loc="upper left")
save(fig, out / "fig5_surge_speed.png")
write_csv(out / "fig5_surge_speed.csv", {k: np.asarray(v) for k, v in rows.items()})
print(f"wrote {out}/fig5_surge_speed.png and .csv")
