"""Distributed fixed-time consensus formation control for PX4 quadrotor swarms."""

__version__ = "0.1.0"
