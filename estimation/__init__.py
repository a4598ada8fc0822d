"""Motion-capture + IMU Kalman fusion (position, velocity, accelerometer bias).

Empty until issue 5; it will be pure numpy/filterpy code with no I/O, like the control core.
"""
