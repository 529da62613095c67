# The runs of current_010.yaml (same seed: the same noise and current direction, run for run)
# steered WITHOUT the current estimate: the EKF estimates the six vessel states only and the
# MPC predicts in still water. Compare its results.jsonl with current_010's run by run to see
# what the offset-free estimate buys.
# 20 runs: 27 s with --workers 2 on the 2-core development machine (the runs that do not
# finish go on to the time limit).
# The plant is the paper fidelity (the spec's default); the current enters it, as every fidelity,
# through the velocity relative to the water.
name: current_010_ekf
course: configs/paths/square.yaml
runs: 20
seed: 5
current:
  kind: uniform
  north: {dist: uniform, low: -0.01, high: 0.01}   # m/s
  east: 0.10                                       # m/s, across the first leg
noise: {position_m: 0.10, heading_deg: 1.0, yaw_rate_deg_s: 0.2}   # as noise.yaml
estimator: ekf             # the six-state EKF only: the MPC does not know the current
solver: rti
success:
  cte_max_m: 2.0         # finished, and never more than 2 m (a quarter of a leg) off the course
