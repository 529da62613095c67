# Cross-current of 0.10 m/s on the 8 m square (configs/paths/square.yaml): about 70 % of
# the cruise speed u_ref = 0.14 m/s, set across the first leg (which runs north), i.e. from
# the west towards the east, with its direction spread by up to +-6 deg (north component
# +-0.01 m/s). The vessel measures position, heading and yaw rate at the realistic level of
# noise.yaml and steers with the offset-free MPC: the EKF also estimates the current and the
# MPC predicts with the estimate. Each run draws its own noise and direction (the same
# seed as the other current spec: run i sees the same noise and direction in both).
# 20 runs: 14 s with --workers 2 on the 2-core development machine.
# The plant is the paper fidelity (the spec's default); the current enters it, as every fidelity,
# through the velocity relative to the water.
name: current_010
course: configs/paths/square.yaml
runs: 20
seed: 5
current:
  kind: uniform
  north: {dist: uniform, low: -0.01, high: 0.01}   # m/s
  east: 0.10                                       # m/s, across the first leg
noise: {position_m: 0.10, heading_deg: 1.0, yaw_rate_deg_s: 0.2}   # as noise.yaml
estimator: ekf-current   # offset-free; "ekf" to see the same runs without the current estimate
solver: rti
success:
  cte_max_m: 2.0         # finished, and never more than 2 m (a quarter of a leg) off the course
