"""The model at the bottom of every layer: the quadrotor plant of paper eq. (1) with its RK4
(``dynamics``), the frame conventions ENU/FLU ↔ NED/FRD and quaternions (``frames``), and
the lab disturbances a mock flies through (``disturbances``). It imports only numpy; the
simulator, the trainer, the control laws, the flight app and the mock all build on it."""
