"""Offline DRL gain optimiser: batched environments, PPO + GAE trainer, policy export.

Only this package imports torch; the flight app and the simulator load exported
policies with :mod:`flightapp.config.policy_file` into the numpy runtime of
:mod:`flightapp.control.policy`.
"""
