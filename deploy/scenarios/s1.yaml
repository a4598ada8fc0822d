# Simulation group 1 (paper Section 5.1). Gains: see deploy/README.md, "How the gains were chosen".
name: s1
graph: ../graphs/s1.yaml
vehicle: ../vehicles/sim_0p8kg.yaml
duration_s: 40.0
dt_s: 0.01
attitude_substeps: 1
neighbour_u: delayed
initial: {spread_m: 0.0, match_reference_velocity: true}
disturbances:
  force_n: {amp_max: 1.0, period_min_s: 2.0, period_max_s: 4.0, sines_per_axis: 1}
  torque_n_m: {amp_max: 0.01, period_min_s: 2.0, period_max_s: 4.0, sines_per_axis: 1}
mass_changes:
  - {drones: [1, 2, 3, 4], start_s: 0.0, end_s: 10.0, delta_kg: -0.2}
  - {drones: [1, 2, 3, 4], start_s: 10.0, end_s: 20.0, delta_kg: 0.2}
control:
  translational: {k1: 0.3, k2: 1.0, k3: 2.0, k4: 2.0, sign_boundary: 0.07}
  attitude: {k1: 2.0, k2: 0.1, k3: 20.0, k4: 100.0, sign_boundary: 0.05}
  translational_ftdo: {omega: [4.0, 4.0, 4.0], switch_threshold: 0.5}
  attitude_ftdo: {omega: [3.5, 3.4, 4.0], switch_threshold: 0.5}
  accel_limit_m_s2: 9.8
  tilt_max_deg: 60.0
metrics: {settle_threshold_m: 0.1}
