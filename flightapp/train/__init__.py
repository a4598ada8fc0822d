"""Offline DRL gain optimiser: batched environments, PPO + GAE trainer, policy export.

Only this package imports torch; the flight app and the simulator load exported
policies through the numpy runtime in :mod:`flightapp.control.policy`.
"""
