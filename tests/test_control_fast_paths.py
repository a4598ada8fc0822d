"""The control code's cheap paths give what the plain numpy ones give (issue 12, deliver 4):
the finiteness checks, the observer's three planes held in one block, the gain policy
without numpy's error state where nothing can overflow, a neighbour's state extrapolated
on floats. ``test_cycle_bits.py`` holds whole flights to the bits recorded before."""

from __future__ import annotations

import copy
import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

from comms.payloads import NeighbourState, Status
from flightapp.app.controller import MAX_EXTRAPOLATION_S, FormationController
from flightapp.config import load_scenario
from flightapp.control.checks import SMALL, all_finite, any_nan
from flightapp.control.ftdo import FixedTimeObserver, FtdoParams
from flightapp.control.gain_contract import gains_from_action, nan_rows
from flightapp.control.policy import GainPolicy
from flightapp.control.trajectory import SineSignals

ROOT = Path(__file__).resolve().parents[1]
SPECIALS = np.array([np.nan, np.inf, -np.inf, 0.0, -0.0, 1e308, -1e308, 5e-324])


def test_finiteness_checks_agree_with_numpy_on_small_and_large_arrays() -> None:
    rng = np.random.default_rng(21)
    seen = {"finite": 0, "not": 0}
    for size in (0, 1, 3, 9, SMALL, SMALL + 1, 500):
        for _ in range(40):
            a = rng.normal(size=size)
            hits = rng.random(size) < rng.choice([0.0, 0.01, 0.2])
            a[hits] = rng.choice(SPECIALS, int(hits.sum()))
            shaped = a.reshape(1, -1) if size % 2 else a
            expected = bool(np.isfinite(a).all())
            seen["finite" if expected else "not"] += 1
            assert all_finite(shaped) == expected
            assert all_finite(np.ones(3), shaped, 2.0) == expected
            assert any_nan(shaped) == bool(np.isnan(a).any())
    assert min(seen.values()) > 20  # both answers were asked for
    assert all_finite() and all_finite(1.0, [2.0, 3.0]) and not all_finite([1.0, np.inf])
    assert any_nan([np.nan]) and not any_nan(np.inf)


def _drive(observers: list[FixedTimeObserver], steps: int, touch: int) -> list[np.ndarray]:
    """Step the observers on the same seeded signal; at step ``touch`` each gets the same
    new z3: the first written in place, the second a new array, the third written in
    place into its deep copy (whose planes no longer view one block)."""
    rng = np.random.default_rng(5)
    out = []
    for k in range(steps):
        y, f = rng.normal(size=(4, 3)), rng.normal(size=(4, 3))
        if k == touch:
            new_z3 = rng.normal(size=(4, 3))
            observers[0].z3[...] = new_z3
            observers[1].z3 = new_z3.copy()
            observers[2] = copy.deepcopy(observers[2])
            observers[2].z3[...] = new_z3
        for obs in observers:
            obs.update(y, f, 0.01)
        out.append(np.stack([np.stack((o.z1, o.z2, o.z3)) for o in observers]))
    return out


def test_observer_planes_replaced_copied_or_handed_out_fly_on_the_same() -> None:
    params = FtdoParams(omega=(3.0, 4.0, 5.0), switch_threshold=0.4)
    observers = [FixedTimeObserver(params, 4) for _ in range(3)]
    start = np.random.default_rng(0).normal(size=(4, 3))
    for obs in observers:
        obs.reset(start, 0.5 * start)
    handed_out = observers[0].z3
    before = handed_out.copy()
    history = _drive(observers, 60, touch=20)
    np.testing.assert_array_equal(handed_out, before)  # a published estimate keeps its value
    assert not np.array_equal(history[-1][0], history[0][0])
    for step in history:
        np.testing.assert_array_equal(step[1], step[0])
        np.testing.assert_array_equal(step[2], step[0])
    obs = observers[0]
    obs.reset_rows(np.array([True, False, False, True]), np.zeros((4, 3)))
    assert not obs.z1[[0, 3]].any() and not obs.z2[[0, 3]].any() and not obs.z3[[0, 3]].any()
    assert obs.z1[1].any()


def _policy(scale: float, rng: np.random.Generator) -> GainPolicy:
    sizes = (6, 16, 16, 9)
    return GainPolicy(
        weights=tuple(rng.normal(0.0, scale, (sizes[i + 1], sizes[i])) for i in range(3)),
        biases=tuple(rng.normal(0.0, scale, sizes[i + 1]) for i in range(3)),
        activations=("tanh", "relu", "linear"),
        obs_mean=rng.normal(size=6),
        obs_var=rng.uniform(1.0, 2.0, 6),  # 1e308 / scale stays finite
        clip_obs=10.0,
        eps=0.01,
        fallback_gains=np.full(9, 0.3),
        loop="position",
        header={},
    )


@pytest.mark.parametrize("scale", [0.5, 1e150])
def test_gain_policy_without_error_state_gives_what_forward_gives(scale: float) -> None:
    """Without the error state exactly where no layer can overflow (the ordinary
    weights): the gains and the counters of :meth:`forward` under it, and no warning on
    hostile observations either way."""
    rng = np.random.default_rng(8)
    pol = _policy(scale, rng)
    assert pol._quiet == (scale < 1.0)
    obs = rng.normal(0.0, 10.0, (300, 6))
    hits = rng.random(obs.shape) < 0.1
    obs[hits] = rng.choice(SPECIALS, int(hits.sum()))

    def expected(x: np.ndarray) -> np.ndarray:
        z = pol.normalise(x)
        nan = nan_rows(z)
        z[nan] = 0.0
        return gains_from_action(pol.forward(z), pol.eps, pol.fallback_gains, nan)[0]

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for i in range(len(obs)):  # one drone's row (a matrix product of its own shape)
            np.testing.assert_array_equal(pol.gains(obs[i : i + 1]), expected(obs[i : i + 1]))
        np.testing.assert_array_equal(pol.gains(obs), expected(obs))
    n_nan = int(np.isnan(obs).any(axis=1).sum())
    assert 0 < n_nan < len(obs)
    assert pol.counters.nan_inputs == 2 * n_nan


def test_a_neighbour_is_carried_forward_on_its_reference_acceleration_not_its_command() -> None:
    """Its position and velocity move by the message's age (clipped to 0 … 0.1 s) at its
    velocity and its place's reference acceleration, on floats as the array formula; its
    ``u`` is a command its motors deliver 20 ms later, and fed forward it coupled two hubs
    into saturation on eight drones (docs/performance.md), so swinging it moves nothing."""
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "p2.yaml")
    app = FormationController(sc.formation, 2, sc.spec.control, sc.vehicle, None)
    rng = np.random.default_rng(3)
    n = len(sc.formation.drone_ids)
    for _ in range(50):
        states = {
            d: NeighbourState(*rng.normal(size=(4, 3)), Status.FLYING, rng.uniform(-0.05, 0.2))
            for d in app.listens_to
        }
        ref_acc = rng.normal(size=(n, 3))
        ages = app._take_neighbours(states, 0.1, ref_acc)
        assert ages.keys() == app.listens_to.keys()
        for d, j in app.listens_to.items():
            s = states[d]
            h = min(max(0.1 - s.t_state_s, 0.0), MAX_EXTRAPOLATION_S)
            acc = ref_acc[j]
            np.testing.assert_array_equal(
                app._pos[j], s.eta_m + (s.eta_dot_m_s + 0.5 * acc * h) * h
            )
            np.testing.assert_array_equal(app._vel[j], s.eta_dot_m_s + acc * h)
            np.testing.assert_array_equal(app._u[j], s.u_m_s2)
            np.testing.assert_array_equal(app._z3[j], s.z3)
        pos, vel = app._pos.copy(), app._vel.copy()
        swung = {d: dataclasses.replace(s, u_m_s2=s.u_m_s2 + 10.0) for d, s in states.items()}
        app._take_neighbours(swung, 0.1, ref_acc)
        np.testing.assert_array_equal(app._pos, pos)
        np.testing.assert_array_equal(app._vel, vel)


def test_prepared_sines_evaluate_as_the_signals_do() -> None:
    sc = load_scenario(ROOT / "deploy" / "scenarios" / "s2.yaml")
    signals = SineSignals.stack([sc.formation.leader, sc.formation.offsets])
    prepared = signals.prepared()
    assert signals.amp.any()
    for t in np.random.default_rng(1).uniform(-5.0, 50.0, 40):
        for a, b in zip(prepared.evaluate(float(t)), signals.evaluate(float(t)), strict=True):
            np.testing.assert_array_equal(a, b)
