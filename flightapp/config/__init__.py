"""The configuration edge: one loader for everything under ``deploy/``.

Every failure is a :class:`ConfigError` whose message is one line naming the file, the
key and the rule; the CLIs print it and exit with status 2.
"""

from flightapp.config.build import (
    FormationConfig,
    Scenario,
    ftdo_params,
    load_formation,
    load_geofence,
    load_scenario,
    load_tuned_gains,
    load_vehicle,
    smc_gains,
    with_tuned_gains,
)
from flightapp.config.errors import ConfigError
from flightapp.safety.limits import SafetyConfig  # built here from deploy/geofence.yaml

__all__ = [
    "ConfigError",
    "FormationConfig",
    "SafetyConfig",
    "Scenario",
    "ftdo_params",
    "load_formation",
    "load_geofence",
    "load_scenario",
    "load_tuned_gains",
    "load_vehicle",
    "smc_gains",
    "with_tuned_gains",
]
