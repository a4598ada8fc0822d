"""Mock PX4 autopilot. ``dynamics`` is the plant shared with the offline simulator."""
