"""Registry of formation controllers the simulator can run.

A controller is a translational law plus an attitude law (both from
:mod:`flightapp.control.loops`). New controllers (the DRL ones) register a
:class:`ControllerSpec` under their name; the CLI, ``compare`` and the tests pick them up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from flightapp.config import Scenario, ftdo_params, smc_gains
from flightapp.control.consensus import ConsensusRows
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import (
    AttitudeLaw,
    AttitudeSmcLoop,
    ConsensusSmcLoop,
    ConstantGains,
    PidAttitudeLoop,
    PidPositionLoop,
    TranslationalLaw,
)
from flightapp.control.pid import AttitudePid, AttitudePidGains, PositionPid, PositionPidGains


@dataclass(frozen=True)
class Controller:
    translational: TranslationalLaw
    attitude: AttitudeLaw


@dataclass(frozen=True)
class ControllerSpec:
    name: str
    description: str
    build: Callable[[Scenario], Controller]


class UnknownControllerError(KeyError):
    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.name = name

    def __str__(self) -> str:
        return f"unknown controller '{self.name}' (available: {', '.join(REGISTRY)})"


REGISTRY: dict[str, ControllerSpec] = {}


def register(spec: ControllerSpec) -> None:
    if spec.name in REGISTRY:
        raise ValueError(f"controller '{spec.name}' is already registered")
    REGISTRY[spec.name] = spec


def get(name: str) -> ControllerSpec:
    try:
        return REGISTRY[name]
    except KeyError:
        raise UnknownControllerError(name) from None


def smc_controller(scenario: Scenario, with_observer: bool) -> Controller:
    """Translational consensus FNTSMC + rotational FNTSMC, with or without both FTDOs."""
    c = scenario.spec.control
    n = scenario.formation.graph.size
    v = scenario.vehicle
    trans_obs = FixedTimeObserver(ftdo_params(c.translational_ftdo), n) if with_observer else None
    att_obs = FixedTimeObserver(ftdo_params(c.attitude_ftdo), n) if with_observer else None
    trans = ConsensusSmcLoop(
        rows=ConsensusRows.of(scenario.formation.graph),
        gains=ConstantGains(smc_gains(c.translational)),
        exponents=SmcExponents(),
        observer=trans_obs,
        drag_over_mass=v.drag_trans_n_s_m / v.mass_kg,
        accel_limit_m_s2=c.accel_limit_m_s2,
    )
    att = AttitudeSmcLoop(
        gains=ConstantGains(smc_gains(c.attitude)),
        exponents=SmcExponents(),
        observer=att_obs,
        inertia=v.inertia,
        drag_rot=v.drag_rot_n_m_s,
        torque_max=v.torque_max,
    )
    return Controller(trans, att)


def pid_controller(scenario: Scenario) -> Controller:
    c = scenario.spec.control
    n = scenario.formation.graph.size
    p, a = c.pid.position, c.pid.attitude

    pos_gains = PositionPidGains(
        pos_p=p.pos_p,
        vel_p=p.vel_p,
        vel_i=p.vel_i,
        vel_d=p.vel_d,
        speed_max_m_s=c.speed_max_m_s,
    )
    att_gains = AttitudePidGains(att_p=a.att_p, rate_p=a.rate_p, rate_i=a.rate_i, rate_d=a.rate_d)
    trans = PidPositionLoop(PositionPid(pos_gains, n), c.accel_limit_m_s2, n)
    att = PidAttitudeLoop(
        AttitudePid(att_gains, n), scenario.vehicle.inertia, scenario.vehicle.torque_max
    )
    return Controller(trans, att)


register(
    ControllerSpec(
        "fntsmc", "① FNTSMC, both loops, no observer", lambda s: smc_controller(s, False)
    )
)
register(
    ControllerSpec("fntsmc-ftdo", "② FNTSMC + FTDO, both loops", lambda s: smc_controller(s, True))
)
register(
    ControllerSpec("pid", "PX4-style cascaded position/velocity/attitude/rate PID", pid_controller)
)

__all__ = ["REGISTRY", "Controller", "ControllerSpec", "UnknownControllerError", "get", "register"]
