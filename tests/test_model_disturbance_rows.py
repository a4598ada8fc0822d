"""The batched lab disturbances (fans, ropes, gusts as rows of drones) against their
single-drone forms and their defining shapes."""

from __future__ import annotations

import math

import numpy as np

from flightapp.model.disturbances import (
    Fan,
    FanField,
    GustRows,
    RopeRows,
    SuspendedMass,
    stack_rows,
    take_rows,
)

FIELDS = (
    FanField((Fan((0.0, 0.0, 1.5), (1.0, 0.0), 0.8),), turbulence=0.2, seed=1),
    FanField(
        (Fan((4.0, 1.0, 1.2), (-1.0, 0.3), 0.5, 1.0, 4.0), Fan((0.0, -4.0, 1.5), (0.0, 1.0), 1.0)),
        turbulence=0.1,
        seed=2,
    ),
    FanField((), seed=3),  # a drone with no fan at all
)


def test_fan_rows_of_several_drones_are_each_drones_field() -> None:
    """Three drones, each its own lab (one fan, two fans, none), at their own positions and
    times: one batched call gives what each drone's FanField gives."""
    rows = stack_rows([f.rows for f in FIELDS])
    assert rows.count == 3 and rows.places == 2
    rng = np.random.default_rng(0)
    for _ in range(50):
        pos = rng.uniform(-3.0, 3.0, (3, 3))
        t = rng.uniform(0.0, 10.0, 3)
        batched = rows.force(pos, t)
        for i, field in enumerate(FIELDS):
            np.testing.assert_allclose(batched[i], field.force(pos[i], float(t[i])), atol=1e-15)
    np.testing.assert_array_equal(rows.force(pos, t)[2], 0.0)
    shuffled = take_rows(rows, [2, 0, 1])
    np.testing.assert_array_equal(shuffled.force(pos[[2, 0, 1]], t[[2, 0, 1]]), batched[[2, 0, 1]])


def test_rope_rows_are_each_drones_suspended_mass() -> None:
    weights = [
        SuspendedMass(0.1, 1.0),
        SuspendedMass(0.05, 2.5, 3.0, 0.35),
        SuspendedMass(0.0, 0.0),
    ]
    rows = stack_rows([w.rows for w in weights])
    for t in np.linspace(0.0, 8.0, 97):
        times = np.array([t, t + 0.3, t])
        batched = rows.force(times)
        for i, w in enumerate(weights):
            np.testing.assert_allclose(batched[i], w.force(float(times[i])), atol=1e-15)
    assert isinstance(rows, RopeRows) and rows.count == 3


def test_a_gust_is_one_minus_cosine_over_its_duration() -> None:
    """Zero before and after, the peak at mid-duration, along its direction, its impulse
    peak · duration / 2; a row without a gust feels nothing."""
    gusts = GustRows.empty(2, 1)
    gusts.direction[0, 0] = (math.cos(0.4), math.sin(0.4), 0.0)
    gusts.peak_n[0, 0], gusts.start_s[0, 0], gusts.duration_s[0, 0] = 1.2, 2.0, 1.5
    t = np.linspace(0.0, 5.0, 50_001)
    force = np.array([gusts.force(np.array([s, s]))[0] for s in t[::100]])
    assert np.all(force[t[::100] < 2.0] == 0.0) and np.all(force[t[::100] > 3.5] == 0.0)
    along = force @ gusts.direction[0, 0]
    np.testing.assert_allclose(np.linalg.norm(force, axis=1), np.abs(along), atol=1e-15)
    np.testing.assert_allclose(gusts.force(np.array([2.75, 2.75]))[0] @ gusts.direction[0, 0], 1.2)
    impulse = sum(gusts.force(np.array([s, s]))[0] @ gusts.direction[0, 0] for s in t) * 1e-4
    np.testing.assert_allclose(impulse, 1.2 * 1.5 / 2.0, rtol=1e-4)
    np.testing.assert_array_equal(gusts.force(np.array([2.75, 2.75]))[1], 0.0)
