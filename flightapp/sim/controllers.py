"""Registry of formation controllers the simulator can run.

A controller is a translational law plus an attitude law (both from
:mod:`flightapp.control.loops`). New controllers (the DRL ones) register a
:class:`ControllerSpec` under their name; the CLI, ``compare`` and the tests pick them up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from flightapp.config import ConfigError, Scenario, ftdo_params, load_tuned_gains, smc_gains
from flightapp.config.paths import DEFAULT_POLICIES
from flightapp.config.policy_file import PolicyFormatError, load_policy, policy_paths
from flightapp.control.consensus import ConsensusRows
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import (
    AttitudeLaw,
    AttitudeSmcLoop,
    ConsensusSmcLoop,
    ConstantGains,
    GainSource,
    PidAttitudeLoop,
    PidPositionLoop,
    TranslationalLaw,
)
from flightapp.control.pid import AttitudePid, AttitudePidGains, PositionPid, PositionPidGains
from flightapp.control.policy import PolicyGainSource

DEFAULT_POLICY_DIR = Path(__file__).resolve().parents[2] / "deploy" / "policies"


@dataclass(frozen=True)
class Controller:
    translational: TranslationalLaw
    attitude: AttitudeLaw


def _always(scenario: Scenario) -> str | None:
    return None


@dataclass(frozen=True)
class ControllerSpec:
    """``unavailable(scenario)`` returns why the controller cannot run there (for example a
    missing policy file), or None."""

    name: str
    description: str
    build: Callable[[Scenario], Controller]
    unavailable: Callable[[Scenario], str | None] = _always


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


def available(scenario: Scenario) -> list[str]:
    """Names of the registered controllers that can run on this scenario."""
    return [name for name, spec in REGISTRY.items() if spec.unavailable(scenario) is None]


def position_policy_path(scenario: Scenario) -> Path:
    """The position-loop policy of a scenario: its ``control.position_policy`` (relative to
    the scenario file) or the shipped ``deploy/policies/position``."""
    rel = scenario.spec.control.position_policy
    return (scenario.path.parent / rel).resolve() if rel else DEFAULT_POLICY_DIR / "position"


def tuned_gains_path(scenario: Scenario) -> Path:
    """CMA-ES constant gains (``python -m flightapp.train.cmaes``) beside the policies."""
    return position_policy_path(scenario).with_name("position_cmaes.json")


def tuned_controller(scenario: Scenario) -> Controller:
    """FNTSMC + FTDO with the CMA-ES constant translational gains (single-drone tuning)."""
    return _constant_translational(scenario, tuned_gains_path(scenario))


def formation_tuned_path(scenario: Scenario) -> Path:
    """CMA-ES constant gains tuned on the formation environment with this scenario
    (``python -m flightapp.train.cmaes --env formation --scenario …``): the fair baseline of
    the formation-trained policy."""
    return DEFAULT_POLICY_DIR / f"position_cmaes_formation_{scenario.path.stem}.json"


FORMATION_POLICY = DEFAULT_POLICIES / "position"
"""The position policy trained on the formation environment, as the flight app flies it with
``--policies deploy/policies/formation``."""


def _tuned_file_missing(path: Path) -> str | None:
    return None if path.is_file() else f"needs CMA-ES gains; missing {path}"


def _constant_translational(scenario: Scenario, path: Path) -> Controller:
    """FNTSMC + FTDO with the constant translational gains of a CMA-ES result file."""
    try:
        gains = load_tuned_gains(path)  # bounded read, finite gains > 0, sign_boundary >= 0
    except ConfigError as exc:
        where = f"{exc.key}: " if exc.key else ""
        raise PolicyFormatError(path, f"not a CMA-ES gain file ({where}{exc.rule})") from None
    return smc_controller(scenario, True, translational_gains=ConstantGains(gains))


def formation_policy_controller(scenario: Scenario) -> Controller:
    """FNTSMC + FTDO with translational gains from the formation-trained position policy and
    constant attitude gains: the controller the flight app flies (PX4's attitude loop is the
    autopilot's there, so no attitude policy acts)."""
    policy = load_policy(FORMATION_POLICY, loop="position")
    source = PolicyGainSource(policy, smc_gains(scenario.spec.control.translational))
    return smc_controller(scenario, True, translational_gains=source)


def _formation_policy_missing(scenario: Scenario) -> str | None:
    missing = [str(p) for p in policy_paths(FORMATION_POLICY) if not p.is_file()]
    return f"needs the formation policy; missing {', '.join(missing)}" if missing else None


def attitude_policy_path(scenario: Scenario) -> Path:
    return position_policy_path(scenario).with_name("attitude")


def _policy_missing(scenario: Scenario) -> str | None:
    json_path, npz_path = policy_paths(position_policy_path(scenario))
    missing = [str(p) for p in (json_path, npz_path) if not p.is_file()]
    return f"needs a trained position policy; missing {', '.join(missing)}" if missing else None


def smc_controller(
    scenario: Scenario, with_observer: bool, translational_gains: GainSource | None = None
) -> Controller:
    """Translational consensus FNTSMC + rotational FNTSMC, with or without both FTDOs.

    ``translational_gains`` replaces the scenario's constant gains (the DRL controllers).
    """
    c = scenario.spec.control
    n = scenario.formation.graph.size
    v = scenario.vehicle
    trans_obs = FixedTimeObserver(ftdo_params(c.translational_ftdo), n) if with_observer else None
    att_obs = FixedTimeObserver(ftdo_params(c.attitude_ftdo), n) if with_observer else None
    trans = ConsensusSmcLoop(
        rows=ConsensusRows.of(scenario.formation.graph),
        gains=translational_gains or ConstantGains(smc_gains(c.translational)),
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


def policy_controller(scenario: Scenario, with_observer: bool) -> Controller:
    """The FNTSMC with translational gains ``k1, k2, k4`` from the DRL position policy;
    ``k3`` and the attitude loop keep the scenario's constants."""
    policy = load_policy(position_policy_path(scenario), loop="position")
    source = PolicyGainSource(policy, smc_gains(scenario.spec.control.translational))
    ctrl = smc_controller(scenario, with_observer, translational_gains=source)
    att_path = attitude_policy_path(scenario)
    if att_path.with_suffix(".json").is_file() and isinstance(ctrl.attitude, AttitudeSmcLoop):
        att_policy = load_policy(att_path, loop="attitude")
        ctrl.attitude.gain_source = PolicyGainSource(
            att_policy, smc_gains(scenario.spec.control.attitude)
        )
    return ctrl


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
register(
    ControllerSpec(
        "fntsmc-ftdo-tuned",
        "② with constant translational gains tuned by CMA-ES on the training distribution",
        tuned_controller,
        lambda s: _tuned_file_missing(tuned_gains_path(s)),
    )
)
register(
    ControllerSpec(
        "cmaes-formation",
        "② with constant translational gains tuned by CMA-ES on the formation environment "
        "with this scenario",
        lambda s: _constant_translational(s, formation_tuned_path(s)),
        lambda s: _tuned_file_missing(formation_tuned_path(s)),
    )
)
register(
    ControllerSpec(
        "formation-policy",
        "② with translational gains from the formation-trained position policy (the flight "
        "app's with `--policies`), constant attitude gains",
        formation_policy_controller,
        _formation_policy_missing,
    )
)
register(
    ControllerSpec(
        "fntsmc-drl",
        "③ FNTSMC, gains from the DRL policies (position; attitude if shipped), no observer",
        lambda s: policy_controller(s, False),
        _policy_missing,
    )
)
register(
    ControllerSpec(
        "proposed",
        "FNTSMC + FTDO, gains from the DRL policies (position; attitude if shipped)",
        lambda s: policy_controller(s, True),
        _policy_missing,
    )
)

__all__ = [
    "REGISTRY",
    "Controller",
    "ControllerSpec",
    "UnknownControllerError",
    "available",
    "get",
    "register",
]
