# PI on surge speed u (commanding f) and PID on heading psi (commanding alpha),
# tuned by kbctrl.pid to a gain-crossover frequency and a phase margin on the
# linear design model at the trim. Read with kbctrl.pid.load_pid_config.
# Add a `gains:` block (as written by `python -m kbctrl.analysis --write-gains`)
# to use fixed gains instead of tuning.

# Controller sample time (s): the loops cross over below about 2 rad/s, where a
# zero-order hold of 0.05 s costs omega dt / 2 < 3 deg of phase.
dt_s: 0.05

# Lowest commanded wave frequency (Hz): below it the wave stops travelling aft and
# alpha's yaw moment vanishes or reverses (see configs/lqr.yaml).
f_min_hz: 0.25

# Equivalent sway/yaw damping of the design model (kbctrl.linearize): describing
# function at half the full-deflection turn rate, about the peak yaw rate of a
# 30 deg heading change on the nonlinear vessel at 2 Hz (0.43 of it with these gains).
damping:
  method: describing_function
  amplitude_frac: 0.5

surge:
  # 1 rad/s: just above the surge pole (0.9 rad/s at 2 Hz), so the PI speeds the
  # response up only modestly; a 0.05 m/s step then asks ~0.7 Hz, inside the
  # 1 Hz of headroom above the 2 Hz cruise trim.
  crossover_rad_s: 1.0
  # 65 deg: a first-order plant plus PI; a high margin keeps the PI zero from
  # causing much overshoot (the loop is type 1).
  phase_margin_deg: 65.0

heading:
  # 0.2 rad/s: the heading gain this implies (~1.3 rad/rad at 2 Hz) makes a 30 deg
  # step ask alpha ~ 0.7 rad for a few seconds, a little beyond alpha_max = 0.555 rad
  # at x_br0 = 13.3 % L_fin: the design step saturates only briefly, so the linear
  # model still predicts it; 0.3 rad/s settles faster but saturates for most of the step.
  crossover_rad_s: 0.2
  # 55 deg: the plant is a double integrator with weak equivalent damping
  # (phase -167 deg at 0.2 rad/s), so the PID must add ~42 deg of lead.
  phase_margin_deg: 55.0
  # Ti = 4 Td: the classical (Ziegler-Nichols) ratio; it gives the PID up to ~56 deg of lead at N = 10.
  ti_over_td: 4.0
  # N = 10: derivative filter time constant Td / N, the usual bound on the noise gain (Kp (1 + N) at high frequency).
  derivative_n: 10.0
