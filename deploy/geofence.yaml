# The lab's safety envelope, read by every flight app (flightapp --geofence).
# World frame = the mocap's ENU frame (z up), metres. Every setpoint is checked so that the
# drone can still stop, braking at brake_accel_m_s2, at least margin_m inside the fence;
# otherwise it brakes and performs `action`. Schema: deploy/README.md.
name: lab-default
box: {x_m: [-4.0, 4.0], y_m: [-4.0, 4.0]}
# polygon_m: [[-4, -4], [4, -4], [4, 4], [-4, 4]]   # instead of box, any simple polygon
floor_m: 0.0
ceiling_m: 3.5
margin_m: 0.3
brake_accel_m_s2: 3.0
action: hold            # hold | land, after braking at a fence
limits: {speed_max_m_s: 3.0, accel_max_m_s2: 19.6, tilt_max_deg: 60.0}  # the paper's envelope
mocap_timeout_s: 0.5    # no accepted mocap for this long in flight: land
neighbours: {stale_after_s: 0.3, land_after_s: 5.0}   # stale: hold; gone this long: land
