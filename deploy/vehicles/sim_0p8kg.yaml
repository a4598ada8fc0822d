# The paper's simulation airframe (authors' code): 0.8 kg, J = diag(4.212e-3, 4.212e-3, 8.255e-3).
# Actuator limits are ours (the paper has none): thrust ≈ 2.5 g, torques of a 250 mm quad.
name: sim_0p8kg
mass_kg: 0.8
inertia_kg_m2: [4.212e-3, 4.212e-3, 8.255e-3]
drag_trans_n_s_m: 1.0e-3
drag_rot_n_m_s: 1.0e-3
gravity_m_s2: 9.8
thrust_max_n: 20.0
torque_max_n_m: [0.5, 0.5, 0.1]
motor_time_constant_s: 0.02  # first-order motor lag, applied by mock_px4
# Quad-X geometry and rotors (the mock's motor model): 250 mm motor to motor on the diagonal.
arm_length_m: 0.125
yaw_moment_per_thrust_m: 0.016  # rotor drag torque / rotor thrust
thrust_curve: 0.0  # PX4 THR_MDL_FAC: 0 = thrust linear in the motor command
