"""The control code's speed-ups change no bit: the simulator's s1 flight (``proposed`` and
``fntsmc-ftdo``, 3 s, seed 0) and the flight app's one-drone step (p1 drone 2, with the
shipped position policy and with the constant gains, 200 periods) give exactly the arrays
recorded in ``tests/data/cycle_bits.npz`` from the code before those cuts (issue 12,
deliver 4).

The record holds the SHA-256 of the shipped policy files it was flown with: a retrained
policy changes the flight, and the record is then written again on purpose with
``python -m tests.test_cycle_bits`` (from the repository root), never to make a
speed-up pass. A change of the app's law alone (2026-12-25: a neighbour carried forward at
constant velocity) rewrites only the app's step, ``python -m tests.test_cycle_bits --app``,
keeping the simulator's flights as recorded. Each of the two holds the kind of CPU that
recorded it (``flightapp.report.machine.cpu_kind``): bit for bit on that kind, to
tolerances elsewhere.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from comms.payloads import NeighbourState, Status
from flightapp.app.controller import FormationController
from flightapp.config import Scenario, load_scenario, smc_gains
from flightapp.config.policy_file import load_policy
from flightapp.control.gain_contract import gains_vector
from flightapp.control.policy import PolicyGainSource
from flightapp.report.machine import cpu_kind
from flightapp.sim.runner import simulate

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "tests" / "data" / "cycle_bits.npz"
POLICY_FILES = tuple(
    ROOT / "deploy" / "policies" / name
    for name in ("position.json", "position.npz", "attitude.json", "attitude.npz")
)
SIM_CONTROLLERS = ("proposed", "fntsmc-ftdo")
APP_KEYS = ("u", "e", "e_dot", "z3", "gains", "rho", "thrust")


def _scenario(name: str, duration_s: float) -> Scenario:
    s = load_scenario(ROOT / "deploy" / "scenarios" / f"{name}.yaml")
    spec = dataclasses.replace(s.spec, duration_s=duration_s)
    return type(s)(s.path, spec, s.formation, s.vehicle)


def _policy_digest() -> str:
    h = hashlib.sha256()
    for path in POLICY_FILES:
        h.update(path.read_bytes())
    return h.hexdigest()


def _app_flight(with_policy: bool, periods: int = 200) -> dict[str, np.ndarray]:
    """Drone 2 of p1 stepping on a seeded, wandering own state and neighbour states: far
    from and near to its observer's estimate, the policy's observation moving."""
    sc = _scenario("p1", 1.0)
    base = smc_gains(sc.spec.control.translational)
    policy = None
    if with_policy:
        network = load_policy(ROOT / "deploy" / "policies" / "position", loop="position")
        policy = PolicyGainSource(network, base)
    app = FormationController(
        sc.formation, 2, sc.spec.control, sc.vehicle, policy, enforce_budget=False
    )
    rng = np.random.default_rng(12)
    pos = app.target(0.0) + 0.3 * rng.standard_normal(3)
    vel = 0.1 * rng.standard_normal(3)
    app.reset(pos, vel)
    others = [d for d in sc.formation.drone_ids if d != 2]
    rec: dict[str, list[np.ndarray]] = {k: [] for k in APP_KEYS}
    for k in range(periods):
        t = 0.01 * k
        pos = pos + 0.02 * rng.standard_normal(3) + (0.5 if k % 50 == 25 else 0.0)
        vel = vel + 0.05 * rng.standard_normal(3)
        nb = {
            d: NeighbourState(
                app.formation.place(d, t) + 0.1 * rng.standard_normal(3),
                0.2 * rng.standard_normal(3),
                0.5 * rng.standard_normal(3),
                0.1 * rng.standard_normal(3),
                Status.FLYING,
                t - 0.02 * rng.random(),
            )
            for d in others
            if k % 7 != 3  # now and then a neighbour's state does not arrive
        }
        out = app.step(t, pos, vel, nb, t, 0.01)
        rho, thrust = app.attitude_thrust(out.u_m_s2, yaw_rad=0.1 * np.sin(t))
        for key, value in zip(
            APP_KEYS,
            (out.u_m_s2, out.e, out.e_dot, out.z3, gains_vector(out.gains), rho, [thrust]),
            strict=True,
        ):
            rec[key].append(np.array(value, dtype=np.float64))
    return {k: np.stack(v) for k, v in rec.items()}


def flights() -> dict[str, np.ndarray]:
    """Everything the record holds, flown by the code as it is now."""
    out: dict[str, np.ndarray] = {}
    scenario = _scenario("s1", 3.0)
    for name in SIM_CONTROLLERS:
        r = simulate(scenario, name, 0)
        out[f"sim_{name}_pos"] = r.pos
    for tag, with_policy in (("policy", True), ("constant", False)):
        for key, value in _app_flight(with_policy).items():
            out[f"app_{tag}_{key}"] = value
    return out


def test_the_record_was_flown_with_the_shipped_policies() -> None:
    with np.load(RECORD) as rec:
        recorded = str(rec["policy_sha256"])
    assert recorded == _policy_digest(), (
        "deploy/policies changed since tests/data/cycle_bits.npz was recorded: "
        "record it again with python -m tests.test_cycle_bits"
    )


SIM_TOLERANCE_M = 0.02
"""How far the simulator's recorded flights may move on a CPU unlike the recording one: numpy
picks its SIMD kernels for sin, tanh and the powers by CPU, and their last-bit differences grow
through the closed loop's fractional powers (on an AVX-512 machine, 2026-12-25: 5.6 mm for
``proposed`` and 2.2 mm for ``fntsmc-ftdo`` over the 3 s, six drones)."""


def test_simulator_and_app_fly_the_recorded_bits() -> None:
    """Bit for bit on the kind of machine that recorded each part (:func:`cpu_kind`; the
    simulator's flights on x86-64 without AVX-512, the CI's). Elsewhere the app's one-drone
    step, open loop, to 1e-9, and the simulator's closed-loop flights to
    :data:`SIM_TOLERANCE_M`; a change of the arithmetic moves the app's step by far more
    than 1e-9."""
    now = flights()
    with np.load(RECORD) as rec:
        assert sorted(k for k in rec.files if k not in META) == sorted(now)
        recorded_on = {group: _recorded_on(rec, group) for group in ("sim", "app")}
        for key, value in now.items():
            assert value.shape == rec[key].shape, key
            assert np.isfinite(value).all(), key
            if recorded_on[key.split("_", 1)[0]] == cpu_kind():
                assert np.array_equal(value, rec[key]), key
            elif key.startswith("sim_"):
                np.testing.assert_allclose(
                    value, rec[key], rtol=0, atol=SIM_TOLERANCE_M, err_msg=key
                )
            else:
                np.testing.assert_allclose(value, rec[key], rtol=1e-9, atol=1e-12, err_msg=key)


META = ("policy_sha256", "sim_cpu", "app_cpu")
FIRST_RECORDING_CPU = "x86-64"
"""the kind of CPU of a record saved before it said (the CI's, without AVX-512)"""


def _recorded_on(rec: Any, group: str) -> str:
    key = f"{group}_cpu"
    return str(rec[key]) if key in rec.files else FIRST_RECORDING_CPU


def write_record(app_only: bool) -> None:
    """Fly everything (or, ``app_only``, the app's step, keeping the simulator's flights and
    their CPU as recorded) and write the record."""
    now = flights()
    meta = {"policy_sha256": np.array(_policy_digest()), "app_cpu": np.array(cpu_kind()),
            "sim_cpu": np.array(cpu_kind())}  # fmt: skip
    if app_only:
        with np.load(RECORD) as rec:
            now |= {k: rec[k] for k in rec.files if k.startswith("sim_") and k not in META}
            meta["sim_cpu"] = np.array(_recorded_on(rec, "sim"))
    RECORD.parent.mkdir(exist_ok=True)
    np.savez_compressed(RECORD, **meta, **now)
    print(f"wrote {RECORD}")


if __name__ == "__main__":
    import sys

    write_record(app_only="--app" in sys.argv[1:])
