"""Paper Fig. 6: the yaw moment M_yaw over the breaking point x_br / L_fin and theta_end,mean.

The hovering case, u = v = 0 (the paper does not state its flow state; this
study reproduces Fig. 6 as hovering), at f = 2 Hz. At hover every force scales with
V_wave^2 = (f lambda)^2, so f only scales the colours: the shape of the map and
the optimum ridge are the same at every f.

The 200 x 100 map (x_br from 0 to 100 % of L_fin, theta_end,mean from 5 to 60
deg) is one vectorised CasADi call (Function.map over the model's forces). The
ridge is the breaking-point optimiser's continuous optimum at each theta_end;
the paper puts the maximum between 13 and 20 % of L_fin.
"""
import math

import numpy as np

from kbctrl.breakpoint.optimise import optimise_breakpoint, yaw_moment_map
from kbctrl.io import write_csv
from kbctrl.model.fin import ray_positions
from kbctrl.model.params import load_params
from kbctrl.plots.common import save, subplots

from _common import out_dir

F_HZ = 2.0
N_X, N_THETA = 200, 100
out = out_dir("fig6")
params = load_params()
l_fin = params.l_fin_m

# The map: one mapped call over 20,000 (x_br, theta_end) points.
x_br = np.linspace(0.0, l_fin, N_X)
theta_end = np.radians(np.linspace(5.0, 60.0, N_THETA))
ymap = yaw_moment_map(params, x_br, theta_end, f_hz=F_HZ)

# The ridge: the continuous optimum at each theta_end of the map.
ridge = [optimise_breakpoint(params, th, F_HZ, "yaw-moment", "hover") for th in theta_end]
ridge_frac = np.array([r.xbr_frac for r in ridge])
ridge_value = np.array([r.value for r in ridge])
ridge_ray = np.array([r.best_ray_frac for r in ridge])

fig, (ax, ax2) = subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.25, 1]})
pc = ax.pcolormesh(100 * ymap.x_br_frac, np.degrees(ymap.theta_end_rad), ymap.m_yaw_nm, shading="auto",
                   cmap="viridis")
ax.contour(100 * ymap.x_br_frac, np.degrees(ymap.theta_end_rad), ymap.m_yaw_nm, levels=10, colors="w",
           linewidths=0.5, alpha=0.6)
fig.colorbar(pc, ax=ax, label="yaw moment M_yaw [N m]")
ax.plot(100 * ridge_frac, np.degrees(theta_end), "r-", lw=2, label="optimum x_br (ridge)")
ax.axvline(13, color="w", ls="--", lw=1.2, label="paper: maximum at 13-20 % L_fin")
ax.axvline(20, color="w", ls="--", lw=1.2)
ax.axhline(math.degrees(params.theta_end_max_rad), color="orange", ls="--", lw=1,
           label=f"theta_end,max = {math.degrees(params.theta_end_max_rad):g} deg")
ax.grid(False)
rays = ax.secondary_xaxis("top")
rays.set_xticks(100 * ray_positions(params) / l_fin, [str(k) for k in range(1, params.n_rays)], fontsize=7)
rays.set_xlabel("ray k (x_br = k L_fin / 15)", fontsize=8)
ax.set_xlabel("breaking point x_br / L_fin [%]")
ax.set_ylabel("theta_end,mean [deg]")
ax.set_title(f"Fig. 6: M_yaw at hover (u = v = 0), f = {F_HZ:g} Hz, {N_X} x {N_THETA} points")
ax.legend(loc="lower right", fontsize=8)

for deg in (20, 30, 40, 45, 60):
    row = int(np.argmin(np.abs(np.degrees(theta_end) - deg)))
    line, = ax2.plot(100 * ymap.x_br_frac, ymap.m_yaw_nm[row],
                     label=f"theta_end = {np.degrees(theta_end[row]):.1f} deg")
    ax2.plot(100 * ridge_frac[row], ridge_value[row], "o", color=line.get_color())
ax2.axvspan(13, 20, color="0.5", alpha=0.15, label="paper: 13-20 % L_fin")
ax2.set_xlabel("breaking point x_br / L_fin [%]")
ax2.set_ylabel("yaw moment M_yaw [N m]")
ax2.set_title(f"Sections of the map (dots: optimum), f = {F_HZ:g} Hz")
ax2.legend(fontsize=8)
save(fig, out / "fig6_yaw_moment.png")

X, TH = np.meshgrid(ymap.x_br_frac, np.degrees(ymap.theta_end_rad))
write_csv(out / "fig6_yaw_moment_map.csv", {"x_br_frac": X.ravel(), "theta_end_deg": TH.ravel(),
                                            "m_yaw_Nm": ymap.m_yaw_nm.ravel()})
write_csv(out / "fig6_ridge.csv", {"theta_end_deg": np.degrees(theta_end), "xbr_opt_frac": ridge_frac,
                                   "m_yaw_opt_Nm": ridge_value, "best_ray_frac": ridge_ray})

i_th, i_x = np.unravel_index(np.argmax(ymap.m_yaw_nm), ymap.m_yaw_nm.shape)
print(f"Fig. 6 (hover, f = {F_HZ:g} Hz): M_yaw on {N_X} x {N_THETA} points, "
      f"largest {ymap.m_yaw_nm.max() * 1e3:.3f} mN m at theta_end = {np.degrees(theta_end[i_th]):.1f} deg, "
      f"x_br = {100 * ymap.x_br_frac[i_x]:.1f} % L_fin")
for deg in (30, 40, 45):
    r = optimise_breakpoint(params, math.radians(deg), F_HZ)
    inside = "inside" if 0.13 <= r.xbr_frac <= 0.20 else "OUTSIDE"
    print(f"  theta_end = {deg} deg: optimum x_br = {100 * r.xbr_frac:.2f} % L_fin ({inside} the paper's 13-20 %), "
          f"M_yaw = {r.value * 1e3:.4f} mN m; best ray {r.best_ray_index} ({100 * r.best_ray_frac:.1f} %), "
          f"{r.best_ray_value * 1e3:.4f} mN m")
in_band = np.degrees(theta_end[(ridge_frac >= 0.13) & (ridge_frac <= 0.20)])
print(f"  the optimum lies in 13-20 % L_fin for theta_end from {in_band.min():.1f} to {in_band.max():.1f} deg; "
      f"it runs from {100 * ridge_frac[0]:.1f} % at {np.degrees(theta_end[0]):.0f} deg to "
      f"{100 * ridge_frac[-1]:.1f} % at {np.degrees(theta_end[-1]):.0f} deg")
print(f"wrote {out}/fig6_yaw_moment.png, fig6_yaw_moment_map.csv, fig6_ridge.csv")
