# Breaking-point sweep: the x_br that maximises the fin's yaw moment over a grid of the
# last ray's mean deflection, the wave frequency and the surge speed (the flow the fin
# turns in: hovering, 0.1 m/s, and the steady straight-swimming speed at each f).
# 5 x 3 x 3 = 45 optimisations of a few milliseconds each: 1.5 s in all on 2 workers, most
# of it starting the workers. Run: python -m kbctrl.campaign --spec configs/campaigns/breakpoint_sweep.yaml
kind: breakpoint
name: breakpoint_sweep
objective: yaw-moment            # or turn-radius / yaw-rate (then no speed_m_s: the steady turn sets it)
theta_end_deg: [10, 20, 30, 40, 45]   # up to the actuator limit theta_end_max = 45 deg
f_hz: [1.0, 2.0, 3.0]                 # up to f_max = 3 Hz
speed_m_s: [hover, 0.1, cruise]       # u in m/s (v = 0), or hover (u = v = 0), or cruise (steady u at f)
fidelity: paper
