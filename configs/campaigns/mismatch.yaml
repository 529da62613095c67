# Model mismatch: the plant's thrust coefficient C_t and surge drag coefficient C_D,surge
# differ from the controller's model by up to +-20 %, each drawn uniformly and independently
# (a plant with less thrust and more drag swims slower than the MPC predicts, and the other
# way round). Still water, the true state measured: only the mismatch differs between runs.
# Set estimator: ekf-current to see how much the offset-free MPC's disturbance estimate
# absorbs of it (the same seed draws the same plants).
# 30 runs: 10 s with --workers 2 on the 2-core development machine.
name: mismatch
course: configs/paths/square.yaml
runs: 30
seed: 20
plant_scale:
  c_t: {dist: uniform, low: 0.8, high: 1.2}
  c_d_surge: {dist: uniform, low: 0.8, high: 1.2}
solver: rti
success:
  cte_max_m: 2.0
