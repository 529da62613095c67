# Measurement noise at the level of a tank-scale test rig, and the MPC steering on the EKF's
# estimate of the six states instead of the true state. Standard deviations, white:
#   position fix 0.10 m: an acoustic (short-baseline) or overhead-camera positioning system in a
#     towing tank or pool resolves about 0.05-0.2 m; 0.1 m is a typical figure;
#   heading 1.0 deg: a MEMS AHRS (magnetometer-aided) holds 0.5-2 deg near steel and pumps;
#   yaw rate 0.2 deg/s: a MEMS gyro's white noise over a 4 Hz sample (~0.05 deg/s) plus its bias
#     instability and drift over a run (0.1-0.3 deg/s), lumped into one white term.
# Still water, no mismatch: only the noise differs between runs.
# 20 runs: 9.5 s with --workers 2 on the 2-core development machine.
name: noise
course: configs/paths/square.yaml
runs: 20
seed: 30
noise: {position_m: 0.10, heading_deg: 1.0, yaw_rate_deg_s: 0.2}
estimator: ekf
solver: rti
success:
  cte_max_m: 2.0
