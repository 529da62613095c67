# LQR on surge speed u (commanding f) and heading psi (commanding alpha), with
# integral action on both (kbctrl.design.lqr). Read with kbctrl.design.lqr.load_lqr_config.
# Weights follow Bryson's rule, Q_ii = 1 / (largest acceptable value)^2 and
# R_jj = 1 / (largest acceptable input change)^2; each comment gives that value.

# Controller sample time (s). The loops cross over below about 2 rad/s; a
# zero-order hold of 0.05 s costs omega dt / 2 < 3 deg of phase there.
dt_s: 0.05

# Lowest commanded wave frequency (Hz). Below it the wave stops travelling aft
# (f <= 0): the trailing segment's thrust, and with it alpha's yaw moment,
# vanishes or reverses sign, and the linear design no longer describes the
# vessel. 0.25 Hz is half the low end of the paper's tested range.
f_min_hz: 0.25

# Equivalent linear sway/yaw damping of the design model (kbctrl.design.linearize):
# the describing function of the quadratic drag for a sinusoid whose amplitude is
# amplitude_frac x the steady turn at full deflection (same f0 and x_br0). Half the
# full-deflection turn rate is about the peak yaw rate of the design manoeuvre, a 30 deg
# heading change, on the nonlinear vessel at 2 Hz (1.15 of it with this LQR, 1.01
# with the PID of configs/pid.yaml); smaller steps turn slower and see less damping.
damping:
  method: describing_function
  amplitude_frac: 0.5

weights:
  Q:
    u: 2500.0      # 1 / (0.02 m/s)^2: 0.02 m/s is ~12 % of the cruise speed at 2 Hz
    psi: 100.0     # 1 / (5.7 deg)^2: a heading error of ~6 deg is worth a full input change
    r: 1000.0      # 1 / (1.8 deg/s)^2: about a quarter of the full-deflection turn rate at 2 Hz (6.7 deg/s); damps the heading
    v: 10000.0     # 1 / (0.01 m/s)^2: used only where sway feeds back on heading (coupled fidelity)
    z_u: 100.0     # 1 / (0.1 m)^2: 0.02 m/s of speed error held for 5 s
    z_psi: 1.0     # 1 / (1 rad s)^2: 10 deg of heading error held for ~6 s; slow integral, little overshoot
  R:
    f: 4.0         # 1 / (0.5 Hz)^2: a quarter of the 2 Hz cruise frequency
    alpha: 13.0    # 1 / (0.28 rad)^2: half of alpha_max at x_br0 = 13.3 % L_fin (0.555 rad)

# Trim frequencies of the gain schedule (Hz): the cruise envelope 0.5 to 3 Hz,
# denser at the low end where the yaw authority (~ f^2) changes fastest in relative terms.
schedule_f0_hz: [0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0]

# What differs on the coupled fidelity (python -m kbctrl.analysis --fidelity coupled);
# everything else above applies to both.
coupled:
  # The exact Jacobian, no equivalent damping. The coupled A has linear sway and yaw
  # damping of its own (the fin's slender-body lift) and an unstable sway-yaw pole at
  # straight cruise (+0.263 1/s at 2 Hz). The describing function would add only the
  # cross-flow drag's damping (0.06 and 0.10 1/s at 2 Hz), which vanishes near straight
  # swimming, and would move that pole to +0.185 1/s: the design would then assume a
  # plant more stable than the one the controller must hold straight. Sway v is a
  # design state here (Q: v above).
  damping:
    method: none
