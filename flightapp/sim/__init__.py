"""Offline formation simulator (paper Algorithm 2): scenarios, controllers, metrics, plots."""
