"""Paper Fig. 8: turning paths after a straight start, turn at t = 10 s.

A: theta_end,mean = 40 deg, x_br / L_fin = 6.7, 13.3 and 20 % (1, 2, 3 ray gaps).
B: x_br / L_fin = 6.7 %, theta_end,mean = 40 and 45 deg.
The paper finds the circle smaller for a smaller x_br and for a larger angle.
Each radius is measured twice: a circle fitted to the last 60 s of the
simulated path, and the steady-state solver's sqrt(u^2 + v^2) / |r|.
"""
import math

import numpy as np

from kbctrl.io import write_csv
from kbctrl.model.fin import alpha_from_theta_end
from kbctrl.model.geometry import fit_circle
from kbctrl.model.params import load_params
from kbctrl.plots.common import save, subplots
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import steady_state

from _common import out_dir

F_HZ, T_TURN_S, T_END_S = 2.0, 10.0, 120.0
out = out_dir("fig8")
params = load_params()
sim = Simulator(params)
panels = {"A": [(1, 40.0), (2, 40.0), (3, 40.0)], "B": [(1, 40.0), (1, 45.0)]}
fig, axes = subplots(1, 2, figsize=(12, 6))
rows = {"panel": [], "x_br_frac": [], "theta_end_deg": [], "alpha_deg": [], "radius_fit_m": [], "radius_steady_m": []}
for (name, cases), ax in zip(panels.items(), axes):
    found = []
    for k, theta in cases:
        x_br = k * params.ray_spacing_m
        alpha = float(alpha_from_theta_end(math.radians(theta), x_br, params))
        res = sim.run(np.zeros(6), Schedule((0.0, T_TURN_S), ((F_HZ, x_br, 0.0), (F_HZ, x_br, alpha))), T_END_S)
        tail = res.t_s > T_END_S - 60
        r_fit = fit_circle(res.states[tail, 0], res.states[tail, 1])[2]
        r_ss = steady_state(params, (F_HZ, x_br, alpha)).turn_radius_m
        frac = x_br / params.l_fin_m
        ax.plot(res.states[:, 1], res.states[:, 0],
                label=f"x_br = {100 * frac:.1f} % L_fin, theta_end = {theta:g} deg: R = {r_fit:.3f} m")
        found.append((r_fit, frac, theta))
        for key, val in zip(rows, (ord(name) - ord("A"), frac, theta, math.degrees(alpha), r_fit, r_ss)):
            rows[key].append(val)
        print(f"Fig. 8{name}: x_br = {100 * frac:4.1f} % L_fin, theta_end = {theta:g} deg (alpha = "
              f"{math.degrees(alpha):.1f} deg): radius {r_fit:.4f} m from the path, {r_ss:.4f} m steady state")
    order = " < ".join(f"{100 * fr:.1f} %/{th:g} deg" for _, fr, th in sorted(found))
    print(f"Fig. 8{name}: radii in increasing order: {order}")
    ax.plot([0], [0], "ko", ms=4, label="start")
    ax.set_xlabel("east y [m]")
    ax.set_ylabel("north x [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Fig. 8{name}: " + ("theta_end = 40 deg" if name == "A" else "x_br = 6.7 % L_fin"))
    ax.legend(loc="lower left", fontsize=8)
fig.suptitle(f"Turning paths, f = {F_HZ:g} Hz, deflection at {T_TURN_S:g} s, {T_END_S:g} s shown")
save(fig, out / "fig8_turning_paths.png")
write_csv(out / "fig8_turning_radii.csv", {k: np.asarray(v, dtype=float) for k, v in rows.items()})
print(f"wrote {out}/fig8_turning_paths.png and fig8_turning_radii.csv")
