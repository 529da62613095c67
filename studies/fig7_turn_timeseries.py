"""Paper Fig. 7: straight swimming from rest, then the trailing segment deflects at t = 10 s.

Case: f = 2 Hz (V_wave = 0.3 m/s at lambda = 0.15 m), theta_end,mean = 40 deg,
and the three breaking points of Fig. 8A (1, 2 and 3 ray gaps: 6.7, 13.3 and
20 % of L_fin). The time series show what the paper describes: at the
deflection the fin's sway force and yaw moment jump to their largest values,
then fall as the sway velocity and yaw rate build up and the drag grows, until
the vessel turns steadily.
"""
import math

import numpy as np

from kbctrl.model.fin import alpha_from_theta_end
from kbctrl.model.params import load_params
from kbctrl.plots.common import plot_timeseries
from kbctrl.sim.simulator import Schedule, Simulator
from kbctrl.sim.steady import steady_state

from _common import out_dir

F_HZ, T_TURN_S, T_END_S, THETA_END_DEG = 2.0, 10.0, 60.0, 40.0
out = out_dir("fig7")
params = load_params()
sim = Simulator(params)
results, labels = [], []
for k in (1, 2, 3):
    x_br = k * params.ray_spacing_m
    alpha = float(alpha_from_theta_end(math.radians(THETA_END_DEG), x_br, params))
    res = sim.run(np.zeros(6), Schedule((0.0, T_TURN_S), ((F_HZ, x_br, 0.0), (F_HZ, x_br, alpha))), T_END_S)
    res.to_csv(out / f"fig7_xbr{k}rays.csv")
    results.append(res)
    frac = 100 * x_br / params.l_fin_m
    labels.append(f"x_br = {frac:.1f} % L_fin (alpha = {math.degrees(alpha):.1f} deg)")
    i_turn = int(round(T_TURN_S / sim.dt_s))
    ss = steady_state(params, (F_HZ, x_br, alpha))
    # The transient: how long after the deflection r takes to reach 90 % of its steady value
    # (the yaw added inertia a_yaw sets it; the steady values do not depend on it).
    after = res.t_s >= T_TURN_S
    t90 = float(res.t_s[after][np.argmax(res.states[after, 5] >= 0.9 * ss.r)] - T_TURN_S)
    print(f"x_br = {frac:4.1f} % L_fin: at the deflection F_sway = {res.tau[i_turn, 1]:+.4f} N, M_yaw = "
          f"{res.tau[i_turn, 2] * 1e3:.3f} mN m; at {T_END_S:g} s F_sway = {res.tau[-1, 1]:+.4f} N, M_yaw = "
          f"{res.tau[-1, 2] * 1e3:.3f} mN m; r = {math.degrees(res.states[-1, 5]):.2f} deg/s "
          f"(steady {math.degrees(ss.r):.2f}), v = {res.states[-1, 4]:+.4f} m/s (steady {ss.v:+.4f}); r reaches 90 % "
          f"of steady {t90:.2f} s after the deflection")
path = plot_timeseries(results, labels, out / "fig7_turn_timeseries.png", mark_t_s=T_TURN_S,
                       title=f"Fig. 7: straight, then turn at {T_TURN_S:g} s (f = {F_HZ:g} Hz, "
                             f"theta_end = {THETA_END_DEG:g} deg)")
print(f"wrote {path}")
