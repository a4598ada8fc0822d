"""Safety of the flight app: the geofence and the monitor that decides when to brake,
hold or land. Pure numpy with the clock passed in, like the control core."""
