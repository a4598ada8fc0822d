# The paper's experiment airframe (Table 5): 0.722 kg, 250 mm wheelbase, 2207 motors on 4S.
# Inertia taken from the simulation airframe (the paper gives none for this frame).
name: exp_0p722kg
mass_kg: 0.722
inertia_kg_m2: [4.212e-3, 4.212e-3, 8.255e-3]
drag_trans_n_s_m: 1.0e-3
drag_rot_n_m_s: 1.0e-3
gravity_m_s2: 9.8
thrust_max_n: 20.0
torque_max_n_m: [0.5, 0.5, 0.1]
motor_time_constant_s: 0.02  # first-order motor lag, applied by mock_px4
