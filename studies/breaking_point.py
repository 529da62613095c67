"""Where to break the fin: the optimum x_br against deflection, speed and turning performance.

Three questions, all at f = 2 Hz on the paper fidelity, each answered by
:func:`kbctrl.breakpoint.optimise_breakpoint` (global over (0, L_fin]):

A. The optimum against theta_end,mean (5 to 60 deg) for the static yaw moment
   (hover, the paper's Fig. 6), the yaw moment at the cruise speed, the
   smallest steady turning radius and the largest steady yaw rate.
B. The yaw-moment optimum against the surge speed, from hovering (u = 0) to the
   straight-swimming cruise speed u_cruise.
C. The turning radius against x_br, and a check through the simulator: the
   turn-radius optimum, the static optimum and the rays, flown from rest.

Why the answers differ
----------------------
The trailing segment pushes on the water that streams past it at the wave's
speed relative to the segment: w2 = V_wave - (u cos alpha - v sin alpha). At
hover the vessel is still and w2 = V_wave whatever the deflection, so the
trade is purely geometric: a longer segment has more area but, for the same
theta_end, a smaller alpha (tan alpha = h_ref sin theta_end / x_br) and a
shorter lever arm (l_te - x_br / 2). That trade peaks at 13-20 % of L_fin.
When the vessel swims, the segment sees the vessel's own motion along it,
u cos alpha, as inflow that eats into w2. The more the segment is deflected,
the less of the surge speed it sees (cos alpha falls), so a short, steeply
deflected segment keeps most of its thrust while a long, shallow one loses it:
the optimum moves to smaller x_br as the speed grows. A steady turn happens at
nearly the cruise speed (the fore segment keeps driving the vessel), so the
turning-radius and yaw-rate optima sit near the cruise yaw-moment optimum, far
below the static one. All forces scale with V_wave^2, so none of these optima
depends on f (only the static moment's size does).

Rays are marked throughout: the robot can only break at x_br = k L_fin / 15.

The coupled fidelity (all terms; term by term in coupled_terms.py) is printed
beside it at the end: its segment term puts the trailing segment's thrust on the
segment's own line, lever l_te - x_br, which moves the static optimum down; and
the vessel is directionally unstable at straight cruise, so its turns are set
as much by that instability as by the fin.
"""
import math

import numpy as np

from kbctrl.breakpoint.optimise import cruise_speed, optimise_breakpoint
from kbctrl.design.linearize import linearize, trim_straight
from kbctrl.io import write_csv
from kbctrl.model.fin import alpha_from_theta_end, ray_positions
from kbctrl.model.geometry import fit_circle
from kbctrl.model.params import load_params
from kbctrl.plots.common import save, subplots
from kbctrl.sim.simulator import Schedule, Simulator

from _common import out_dir

F_HZ = 2.0
THETAS_DEG = np.arange(5.0, 60.1, 2.5)
SPEED_THETAS_DEG = (30.0, 40.0, 45.0)
T_TURN_S, T_END_S = 10.0, 150.0
out = out_dir("breaking_point")
params = load_params()
l_fin = params.l_fin_m
rays = ray_positions(params)
theta_max_deg = math.degrees(params.theta_end_max_rad)
u_cruise = cruise_speed(params, F_HZ)


def mark_rays(ax, horizontal):
    for k, x in enumerate(rays, start=1):
        if x / l_fin > 0.42:
            break
        (ax.axhline if horizontal else ax.axvline)(100 * x / l_fin, color="0.6", lw=0.7, ls=":")
        if horizontal:
            ax.annotate(f"ray {k}", (1.0, 100 * x / l_fin), xycoords=("axes fraction", "data"), fontsize=7,
                        color="0.4", xytext=(2, -3), textcoords="offset points")


# A. The optimum against theta_end,mean.
cases = {"yaw moment, hover": ("yaw-moment", "hover"), "yaw moment, cruise": ("yaw-moment", "cruise"),
         "smallest turning radius": ("turn-radius", "hover"), "largest yaw rate": ("yaw-rate", "hover")}
by_theta = {name: [optimise_breakpoint(params, math.radians(t), F_HZ, obj, flow) for t in THETAS_DEG]
            for name, (obj, flow) in cases.items()}
cols = {"theta_end_deg": THETAS_DEG}
for name, results in by_theta.items():
    key = name.replace(", ", "_").replace(" ", "_")
    cols[f"{key}_xbr_frac"] = np.array([r.xbr_frac for r in results])
    cols[f"{key}_value"] = np.array([r.value for r in results])
    cols[f"{key}_best_ray_frac"] = np.array([r.best_ray_frac for r in results])
write_csv(out / "optimum_vs_theta_end.csv", cols)

# B. The yaw-moment optimum against the surge speed, hover to cruise.
speeds = np.linspace(0.0, u_cruise, 21)
by_speed = {t: [optimise_breakpoint(params, math.radians(t), F_HZ, "yaw-moment", (u, 0.0)) for u in speeds]
            for t in SPEED_THETAS_DEG}
cols = {"u_m_s": speeds, "u_over_u_cruise": speeds / u_cruise}
for t, results in by_speed.items():
    cols[f"theta{t:g}_xbr_frac"] = np.array([r.xbr_frac for r in results])
    cols[f"theta{t:g}_m_yaw_Nm"] = np.array([r.value for r in results])
    cols[f"theta{t:g}_best_ray_frac"] = np.array([r.best_ray_frac for r in results])
write_csv(out / "optimum_vs_speed.csv", cols)

# C. Turning radius against x_br (the optimiser's bracketing grid: steady states), and the simulator.
turns = {t: optimise_breakpoint(params, math.radians(t), F_HZ, "turn-radius") for t in SPEED_THETAS_DEG}
statics = {t: optimise_breakpoint(params, math.radians(t), F_HZ) for t in SPEED_THETAS_DEG}
grid = turns[40.0].grid_x_br_m
write_csv(out / "turn_radius_vs_xbr.csv", {"x_br_frac": grid / l_fin,
                                           **{f"theta{t:g}_radius_m": r.grid_values for t, r in turns.items()}})

sim = Simulator(params)


def fly(x_br, theta_deg):
    """Straight for T_TURN_S, then the deflection: the path and its fitted radius over the last 60 s."""
    alpha = float(alpha_from_theta_end(math.radians(theta_deg), x_br, params))
    res = sim.run(np.zeros(6), Schedule((0.0, T_TURN_S), ((F_HZ, x_br, 0.0), (F_HZ, x_br, alpha))), T_END_S)
    tail = res.t_s > T_END_S - 60.0
    return res, fit_circle(res.states[tail, 0], res.states[tail, 1])[2]


flights = {"turn-radius optimum": turns[40.0].x_br_m, "static yaw-moment optimum": statics[40.0].x_br_m,
           "ray 1": rays[0], "ray 2": rays[1], "ray 3": rays[2]}
flown = {name: fly(x, 40.0) for name, x in flights.items()}
write_csv(out / "simulated_turns_theta40.csv", {"x_br_frac": np.array(list(flights.values())) / l_fin,
                                                "radius_fit_m": np.array([r for _, r in flown.values()])})

# Figures.
fig, axes = subplots(2, 2, figsize=(13, 10))
ax = axes[0, 0]
styles = {"yaw moment, hover": "-", "yaw moment, cruise": "--", "smallest turning radius": "-",
          "largest yaw rate": ":"}
for name, results in by_theta.items():
    ax.plot(THETAS_DEG, [100 * r.xbr_frac for r in results], styles[name], lw=2 if name != "largest yaw rate" else 2.5,
            label=name)
ax.axhspan(13, 20, color="0.5", alpha=0.15, label="paper: 13-20 % L_fin (Fig. 6)")
ax.axvline(theta_max_deg, color="orange", ls="--", lw=1, label=f"theta_end,max = {theta_max_deg:g} deg")
mark_rays(ax, horizontal=True)
ax.set_xlabel("theta_end,mean [deg]")
ax.set_ylabel("optimum x_br / L_fin [%]")
ax.text(32, 1.0, "cruise, turn-radius and yaw-rate\noptima nearly coincide", fontsize=8, color="0.3")
ax.set_title(f"A. Optimum breaking point, f = {F_HZ:g} Hz")
ax.legend(fontsize=8, loc="upper left")

ax = axes[0, 1]
for t, results in by_speed.items():
    ax.plot(100 * speeds / u_cruise, [100 * r.xbr_frac for r in results], label=f"theta_end = {t:g} deg")
ax.axhspan(13, 20, color="0.5", alpha=0.15, label="paper: 13-20 % L_fin")
mark_rays(ax, horizontal=True)
ax.set_xlabel(f"surge speed u / u_cruise [%] (u_cruise = {u_cruise:.3f} m/s at f = {F_HZ:g} Hz)")
ax.set_ylabel("yaw-moment optimum x_br / L_fin [%]")
ax.set_title("B. Yaw-moment optimum from hovering to cruise (v = 0)")
ax.legend(fontsize=8, loc="upper right")

ax = axes[1, 0]
for t, res in turns.items():
    line, = ax.plot(100 * grid / l_fin, res.grid_values, label=f"theta_end = {t:g} deg")
    ax.plot(100 * res.xbr_frac, res.value, "o", color=line.get_color())
    st = statics[t]
    r_static = float(np.interp(st.x_br_m, grid, res.grid_values))
    ax.plot(100 * st.xbr_frac, r_static, "s", mfc="none", color=line.get_color())
ax.plot([], [], "ko", label="turn-radius optimum")
ax.plot([], [], "ks", mfc="none", label="static yaw-moment optimum")
mark_rays(ax, horizontal=False)
ax.set_xlim(0, 42)
ax.set_ylim(1.0, 3.0)
ax.set_xlabel("breaking point x_br / L_fin [%] (dotted: rays)")
ax.set_ylabel("steady turning radius [m]")
ax.set_title("C. Turning radius against x_br (independent of f)")
ax.legend(fontsize=8, loc="upper right")

ax = axes[1, 1]
for name, (res, radius) in flown.items():
    ax.plot(res.states[:, 1], res.states[:, 0],
            label=f"{name}: x_br = {100 * flights[name] / l_fin:.1f} % L_fin, R = {radius:.3f} m")
ax.plot([0], [0], "ko", ms=4, label="start")
ax.set_xlabel("east y [m]")
ax.set_ylabel("north x [m]")
ax.set_aspect("equal", adjustable="datalim")
ax.set_title(f"D. Simulated turns, theta_end = 40 deg, f = {F_HZ:g} Hz (deflect at {T_TURN_S:g} s)")
ax.legend(fontsize=7, loc="lower left")
save(fig, out / "breaking_point.png")

# Findings.
print(f"Breaking point, paper fidelity, f = {F_HZ:g} Hz (cruise speed u_cruise = {u_cruise:.4f} m/s):")
for t in SPEED_THETAS_DEG:
    s, c = statics[t], by_speed[t][-1]
    inside = "inside" if 0.13 <= s.xbr_frac <= 0.20 else "OUTSIDE"
    print(f"  theta_end = {t:g} deg: static optimum {100 * s.xbr_frac:.2f} % L_fin ({inside} the paper's 13-20 %), "
          f"cruise optimum {100 * c.xbr_frac:.2f} %, turn-radius optimum {100 * turns[t].xbr_frac:.2f} %")
hover = np.array([r.xbr_frac for r in by_theta["yaw moment, hover"]])
band = THETAS_DEG[(hover >= 0.13) & (hover <= 0.20)]
print(f"  The static optimum lies in 13-20 % L_fin for theta_end = {band.min():g} to {band.max():g} deg (of 5-60 "
      f"deg); below {band.min():g} deg it drops to {100 * hover[0]:.1f} % at 5 deg.")
for t, results in by_speed.items():
    fr = np.array([r.xbr_frac for r in results])
    half = fr[np.argmin(np.abs(speeds - 0.5 * u_cruise))]
    print(f"  Swimming moves the yaw-moment optimum down (theta_end = {t:g} deg): {100 * fr[0]:.1f} % at hover, "
          f"{100 * half:.1f} % at half the cruise speed, {100 * fr[-1]:.1f} % at cruise; the moment itself drops "
          f"from {results[0].value * 1e3:.3f} to {results[-1].value * 1e3:.3f} mN m.")
for t in SPEED_THETAS_DEG:
    tr, st = turns[t], statics[t]
    r_at_static = float(np.interp(st.x_br_m, grid, tr.grid_values))
    print(f"  Tightest turn at theta_end = {t:g} deg: x_br = {100 * tr.xbr_frac:.2f} % L_fin, radius {tr.value:.3f} m; "
          f"best ray {tr.best_ray_index} ({100 * tr.best_ray_frac:.1f} %), radius {tr.best_ray_value:.3f} m; at the "
          f"static optimum ({100 * st.xbr_frac:.1f} %) the radius is {r_at_static:.3f} m "
          f"({100 * (r_at_static / tr.value - 1):.0f} % larger).")
turn_rays = sorted({r.best_ray_index for r in by_theta["smallest turning radius"]})
rate_rays = sorted({r.best_ray_index for r in by_theta["largest yaw rate"]})
print(f"  A pilot should break at ray {', '.join(map(str, turn_rays))} for the tightest turn (over theta_end = "
      f"{THETAS_DEG[0]:g}-{THETAS_DEG[-1]:g} deg; ray {', '.join(map(str, rate_rays))} for the fastest yaw rate).")
print("  Simulated from rest at theta_end = 40 deg (circle fitted to the last 60 s of the path):")
for name, (_, radius) in flown.items():
    print(f"    {name:27s} x_br = {100 * flights[name] / l_fin:5.2f} % L_fin: radius {radius:.3f} m")
# The coupled fidelity, all terms on, for comparison.
coupled = optimise_breakpoint(params, math.radians(40), F_HZ, "turn-radius", fidelity="coupled")
coupled_static = {t: optimise_breakpoint(params, math.radians(t), F_HZ, fidelity="coupled") for t in SPEED_THETAS_DEG}
coupled_ray1 = float(np.interp(rays[0], coupled.grid_x_br_m, coupled.grid_values))
coupled_at_paper_static = float(np.interp(statics[40.0].x_br_m, coupled.grid_x_br_m, coupled.grid_values))
lin = linearize(params, trim_straight(params, F_HZ, rays[1], "coupled"), "coupled", damping="none")
unstable = float(np.linalg.eigvals(lin.A[4:6, 4:6]).real.max())
print("  Coupled fidelity (Coriolis with the Munk moment x k_munk, the fin's slender-body lift, strip cross-flow, the "
      "segment's own line): the static optimum is "
      + ", ".join(f"{100 * r.xbr_frac:.2f} %" for r in coupled_static.values())
      + f" at theta_end = {', '.join(f'{t:g}' for t in SPEED_THETAS_DEG)} deg (the lever l_te - x_br falls faster "
      f"than the paper's l_te - x_br / 2). At straight cruise the vessel is directionally unstable (sway-yaw pole "
      f"{unstable:+.3f} 1/s at {F_HZ:g} Hz), so with the fin straight it does not hold a line. Its full-deflection "
      f"turn hardly depends on x_br: at theta_end = 40 deg the tightest is at x_br = {100 * coupled.xbr_frac:.1f} % "
      f"L_fin (radius {coupled.value:.3f} m), {coupled_ray1:.3f} m at ray 1 and {coupled_at_paper_static:.3f} m at "
      f"the paper's static optimum; its best ray is ray {coupled.best_ray_index}.")
print(f"wrote {out}/breaking_point.png and optimum_vs_theta_end.csv, optimum_vs_speed.csv, turn_radius_vs_xbr.csv, "
      f"simulated_turns_theta40.csv")
