"""The app's attitude propagation between mocap poses (``flightapp.app.sensing``)."""

from __future__ import annotations

import numpy as np
import pytest

from flightapp.app.sensing import AttitudeTracker, _rotation


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def expm_series(a: np.ndarray, terms: int = 30) -> np.ndarray:
    out, term = np.eye(3), np.eye(3)
    for k in range(1, terms):
        term = term @ a / k
        out = out + term
    return out


@pytest.mark.parametrize("seed", range(5))
def test_rotation_is_the_exponential_of_the_rate(seed: int) -> None:
    rng = np.random.default_rng(seed)
    omega = rng.normal(scale=3.0, size=3)  # rad/s, a hard turn
    for dt in (0.0025, 0.005, 0.1):
        r = _rotation(omega, dt)
        np.testing.assert_allclose(r, expm_series(skew(omega) * dt), atol=1e-14)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-14)
    assert np.array_equal(_rotation(np.zeros(3), 0.005), np.eye(3))


def test_the_tracker_replays_the_gyro_since_the_capture() -> None:
    """A pose captured 10 ms ago, while the body turned at 2 rad/s about z, is carried
    forward by the gyro samples that came after its capture time."""
    tracker = AttitudeTracker()
    rate = np.array([0.0, 0.0, 2.0])
    for t in (0.005, 0.010, 0.015, 0.020):
        tracker.on_gyro(t, rate)
    tracker.on_pose(0.010, np.eye(3))  # captured at 10 ms, arrives at 20 ms
    np.testing.assert_allclose(tracker.r, _rotation(rate, 0.010), atol=1e-15)
