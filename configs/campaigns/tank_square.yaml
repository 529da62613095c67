# The tank benchmark: a 4 m square with 0.25 m acceptance circles, a 0.05 m/s cross-current from
# the pumps (direction drawn within +-10 deg of east), the sensors of noise.yaml and the
# offset-free MPC (the EKF estimates the current, the MPC predicts with it) on the planned-path
# guidance. Start poses drawn within +-0.1 m and +-10 deg. Success: finished, with no missed
# approach (a planned loop back to a waypoint whose circle the vessel missed). Remove
# mpc_settings to run the LOS guidance (its loop-backs are not counted: it has no plan to miss).
name: tank_square
course: configs/paths/tank_square.yaml
acceptance_radius_m: 0.25   # the tank's circles, whatever the course file says: swap the course to run another one here
runs: 100
seed: 42
current:
  kind: uniform
  north: {dist: uniform, low: -0.0087, high: 0.0087}   # m/s: +-10 deg of a 0.05 m/s current
  east: 0.05                                          # m/s, across the first leg
noise: {position_m: 0.10, heading_deg: 1.0, yaw_rate_deg_s: 0.2}
estimator: ekf-current
start_offset:
  x_m: {dist: uniform, low: -0.1, high: 0.1}
  y_m: {dist: uniform, low: -0.1, high: 0.1}
  psi_deg: {dist: uniform, low: -10.0, high: 10.0}
solver: rti
mpc_settings:                     # the planned-path guidance, planned in the water's frame for the pumps' current
  guidance: plan                  # known beforehand (the EKF starts from it); each later plan takes the EKF's
  plan_in_current: true           # estimate, but a moving estimate alone does not replan. 100 runs: 99 clean,
  plan_replan_on_current: false   # 100 finished (OSQP with one iteration a sample: 87, 93). Without the prior (40
                                  # runs, OSQP, one iteration a sample): 28 clean, 37 finished
  current_prior_east_m_s: 0.05
  current_prior_sigma_m_s: 0.02   # known to +-0.02 m/s: the pumps' current is measured (0.1 is for an unknown one)
success:
  missed_approaches: 0
