# Experiment group 1 as a simulation (paper Section 6.1): 4 drones, 0.722 kg frame.
name: p1
graph: ../graphs/p1.yaml
vehicle: ../vehicles/exp_0p722kg.yaml
duration_s: 40.0
dt_s: 0.01
attitude_substeps: 1
initial: {spread_m: 0.0, match_reference_velocity: true}
disturbances:
  force_n: {amp_max: 1.0, period_min_s: 2.0, period_max_s: 4.0, sines_per_axis: 1}
  torque_n_m: {amp_max: 0.01, period_min_s: 2.0, period_max_s: 4.0, sines_per_axis: 1}
control:
  # sign_boundary 0.3 (the simulator's s1/s2 use 0.07): flown through PX4 the loop sees
  # 20 ms of motor lag and about one period of delay, and a thin boundary layer chatters.
  # bench/bench_lockstep.py (deploy/README.md, "Flight gains"): 13.2 -> 5.1 cm RMS.
  translational: {k1: 0.3, k2: 1.0, k3: 2.0, k4: 2.0, sign_boundary: 0.3}
  attitude: {k1: 2.0, k2: 0.1, k3: 20.0, k4: 100.0, sign_boundary: 0.05}
  accel_limit_m_s2: 9.8
metrics: {settle_threshold_m: 0.1}
