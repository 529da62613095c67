# PI on surge speed u (commanding f) and PID on heading psi (commanding alpha),
# tuned by kbctrl.design.pid to a gain-crossover frequency and a phase margin on the
# linear design model at the trim. Read with kbctrl.design.pid.load_pid_config.
# Add a `gains:` block (as written by `python -m kbctrl.analysis --write-gains`)
# to use fixed gains instead of tuning (then there is no gain schedule).

# Controller sample time (s): the loops cross over below about 2 rad/s, where a
# zero-order hold of 0.05 s costs omega dt / 2 < 3 deg of phase.
dt_s: 0.05

# Lowest commanded wave frequency (Hz): below it the wave stops travelling aft and
# alpha's yaw moment vanishes or reverses (see configs/lqr.yaml).
f_min_hz: 0.25

# Equivalent sway/yaw damping of the design model (kbctrl.design.linearize): describing
# function at half the full-deflection turn rate. With the heading loop below, that
# is the peak yaw rate of the design manoeuvre, a 30 deg heading change, on the
# nonlinear vessel at 2 Hz (1.01 of it), so the design model has the damping the
# step meets.
damping:
  method: describing_function
  amplitude_frac: 0.5

# The crossovers below hold at this trim frequency (Hz). Every rate of the model
# scales with the wave speed f lambda (all forces are quadratic in velocity), so the
# plant at f0 is the plant at 2 Hz in a time scaled by 2 Hz / f0, and the PID is
# tuned at every f0 to crossover x f0 / spec_f0_hz: the same loop in the vessel's
# own time (Kp unchanged, Ti and Td scaling with 1 / f0). Gains tuned at 2 Hz and
# held at 0.5 Hz cross over four times too fast for the slow vessel: unstable.
spec_f0_hz: 2.0

# Trim frequencies of the gain schedule (Hz), as configs/lqr.yaml's: the PID is
# retuned at each and its gains interpolated in the measured surge speed.
schedule_f0_hz: [0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]

surge:
  # 1 rad/s: just above the surge pole (0.9 rad/s at 2 Hz), so the PI speeds the
  # response up only modestly; a 0.05 m/s step then asks ~0.7 Hz, inside the
  # 1 Hz of headroom above the 2 Hz cruise trim.
  crossover_rad_s: 1.0
  # 65 deg: a first-order plant plus PI; a high margin keeps the PI zero from
  # causing much overshoot (the loop is type 1).
  phase_margin_deg: 65.0

heading:
  # 0.25 rad/s: the heading gain this implies (~1.7 rad/rad at 2 Hz) makes a 30 deg
  # step ask alpha ~ 0.9 rad for a few seconds, beyond alpha_max = 0.555 rad at
  # x_br0 = 13.3 % L_fin, but alpha sits at its limit for only 3 % of the run, so the
  # linear model still predicts the step (within 5 %). 0.2 rad/s settles far later
  # (a slow integral tail, 70 s against 39 s); 0.3 rad/s saturates longer and the
  # prediction error grows to 13 %.
  crossover_rad_s: 0.25
  # 55 deg: the plant is a double integrator with weak equivalent damping
  # (phase -167 deg at 0.25 rad/s), so the PID must add ~42 deg of lead.
  phase_margin_deg: 55.0
  # Ti = 4 Td: the classical (Ziegler-Nichols) ratio; it gives the PID up to ~56 deg of lead at N = 10.
  ti_over_td: 4.0
  # filtered: the derivative of the measured heading through a first-order filter.
  derivative: filtered
  # N = 10: derivative filter time constant Td / N, the usual bound on the noise gain (Kp (1 + N) at high frequency).
  derivative_n: 10.0

# What differs on the coupled fidelity (python -m kbctrl.analysis --fidelity coupled).
coupled:
  # The exact Jacobian, as in configs/lqr.yaml: the coupled A is damped by the fin's
  # lift and unstable (+0.263 1/s at 2 Hz); the cross-flow's describing function would
  # hide part of that instability.
  damping:
    method: none
  heading:
    # 0.75 rad/s at 2 Hz: well above the unstable pole (0.263 rad/s), about where the
    # LQR's heading loop crosses over (0.79 rad/s). Slower loops leave the nonlinear
    # 30 deg step creeping (not settled in 100 s at 0.6 rad/s and 58 deg).
    crossover_rad_s: 0.75
    # 56 deg: the plant's phase is -203 deg at 0.75 rad/s (the integrator and the
    # unstable pole), so the PID must add 79 deg of lead: more than a filtered
    # derivative at N = 10 can (56 deg), hence the yaw rate below.
    phase_margin_deg: 56.0
    # Ti = 20 Td (134 s at 2 Hz): a slow integral, there for model error only (still
    # water needs no steady alpha). A faster one winds up during the turn and the
    # nonlinear step creeps back: overshoot 8.0 % and settling 72 s at Ti = 6 Td,
    # 4.2 % and 68 s at 10 Td, against 1.2 % and 16 s at 20 Td.
    ti_over_td: 20.0
    # yaw_rate: the derivative is the measured yaw rate r = psi' (a gyro): no filter
    # lag, no N. The noise gain is Kp Td (~36 rad of alpha per rad/s) on the gyro.
    derivative: yaw_rate
