# An iris-like quadrotor: PX4's SITL airframe as gazebo-classic models it (PX4's
# `make px4_sitl gazebo-classic_iris`; PX4-SITL_gazebo-classic models/iris/iris.sdf.jinja
# and worlds/empty.world), mapped onto this project's motor model (flightapp/model/airframe.py:
# quad-X, one thrust curve, one motor lag). With it the world hovers at the motor command
# PX4 needs for its iris, about 0.705 (tests/test_vehicle_files.py derives it).
#
# Every approximation, against Gazebo's model:
# - Rotor speed: Gazebo sets ω = 1000 u + 100 rad/s for a motor command u in [0, 1] while
#   armed (0 disarmed), at most 1100, and thrust F = 5.84e-6 ω|ω| N: F = 7.0664 N at u = 1.
#   Here F = (thrust_max_n / 4) ((1 - k) u + k u²). thrust_max_n = 4 × 7.0664 N, so full
#   thrust is exact, and k = 0.8147 makes the hover thrust exact too (k = (u_h - s)/(u_h - u_h²)
#   with u_h = 0.70535, s = 3.7878 / 7.0664). In between the two curves differ by under
#   0.002 N a rotor above hover and by at most 0.034 N for u in [0.2, 0.7]; at u = 0 Gazebo's
#   armed idle (ω = 100 rad/s) gives 0.058 N a rotor, this model none. Gazebo's loss of
#   thrust with axial airspeed (linear, to zero at 25 m/s) is left out: 4 % of thrust in a
#   1 m/s climb, 12 % at the lab envelope's 3 m/s (deploy/geofence.yaml); none at hover.
# - Motor lag: Gazebo filters ω with 0.0125 s going up and 0.025 s going down; this model
#   has one first-order lag on the rotor thrust (around hover δF/F = 2 δω/ω, so the same
#   time constant). 0.01875 s, their mean, gives a differential torque step (one motor up,
#   its opposite down) the same mean delay as Gazebo's pair of lags.
# - Geometry: Gazebo's rotors sit at (0.13, ±0.22) in front and (−0.13, ±0.20) behind (x
#   forward, y left): moment arms 0.13 m in pitch and 0.21 m (mean) in roll. This model is
#   a symmetric X with one arm a/√2 on both axes: 0.1652 m, their geometric mean, so roll
#   authority is 21 % below Gazebo's and pitch authority 27 % above (the same factor 1.27
#   each way). arm_length_m = 0.1652 × √2. Motor order and spin are PX4's and Gazebo's:
#   1 front-right CCW, 2 back-left CCW, 3 front-left CW, 4 back-right CW.
#   PX4's own allocation uses its CA_ROTOR* parameters, not this file.
# - Yaw: Gazebo's momentConstant 0.06 m (rotor drag torque / thrust): exact.
# - Mass: base_link 1.5 + /imu_link 0.015 + gps0 0.01 + 4 rotors × 0.005 = 1.545 kg, all
#   carried rigidly. Inertia: base_link's alone. In Gazebo the four rotor links add about
#   1.4e-3 kg m² about x, 0.9e-3 about y (their 0.005 kg at the arms plus their disks) and
#   1.2e-3 about z (2-5 %); left out, so J_x = J_y as in base_link. The IMU and GPS links
#   sit at the centre and add nothing that matters (1e-5 kg m² and less).
# - Gravity: worlds/empty.world's 9.8066 m/s².
# - Drag: Gazebo has no air drag on the body; its rotor drag is 1.75e-4 · ω · v in the rotor
#   plane, per rotor: 4 × 1.75e-4 × 805 rad/s = 0.56 N s/m horizontally at hover. This model
#   has one linear drag on all three axes, so vertical motion gets 0.56 N s/m too where
#   Gazebo has none. Rotational drag: none in Gazebo's roll and pitch; its rotor drag damps
#   yaw by about 0.034 N m s, left out (one coefficient here would put it on roll and pitch).
#   Gazebo's rolling moment (1e-6 · ω · v) is left out.
# - Torque limits: set just above what the rotors can give (2 × 7.0664 N × 0.1652 m = 2.335
#   N m in roll and pitch, 2 × 7.0664 N × 0.06 m = 0.848 N m in yaw), so the world's clip
#   never acts and the rotors are the limit, as in Gazebo. The mock's own firmware (not
#   PX4) limits its attitude loop to these too.
name: iris
mass_kg: 1.545
inertia_kg_m2: [0.029125, 0.029125, 0.055225]
drag_trans_n_s_m: 0.56
drag_rot_n_m_s: 0.0
gravity_m_s2: 9.8066
thrust_max_n: 28.2656  # 4 × 5.84e-6 × 1100²; hover 1.545 × 9.8066 = 15.15 N
torque_max_n_m: [2.34, 2.34, 0.85]
motor_time_constant_s: 0.01875
arm_length_m: 0.23367  # centre to motor; a/√2 = 0.16523 m on both axes
yaw_moment_per_thrust_m: 0.06
thrust_curve: 0.8147
# The world's magnetometer and barometer at PX4's default home (Zurich, 47.397742 N,
# 8.545594 E, 488 m; PX4_HOME_LAT/LON/ALT), as both of PX4's simulators put it. The field
# is jMAVSim's for Zurich (|B| = 0.480 gauss, inclination 63.4°, declination 2.7°); Gazebo
# looks it up in the World Magnetic Model at the vehicle's position. PX4's EKF2_MAG_CHECK
# compares |B| with the World Magnetic Model at its home within EKF2_MAG_CHK_STR (0.2 gauss),
# so a lab elsewhere gives its own field and altitude here and PX4 the same home.
sensors:
  earth_field_ned_gauss: [0.21506, 0.01021, 0.42974]  # north, east, down
  home_alt_amsl_m: 488.0
