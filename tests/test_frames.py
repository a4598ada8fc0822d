"""Frame and quaternion conventions at the MAVLink boundary (round trips and known cases)."""

from __future__ import annotations

import numpy as np

from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.model import frames
from flightapp.model.dynamics import thrust_direction

RNG = np.random.default_rng(0)


def test_world_and_body_maps_are_involutions() -> None:
    v = RNG.normal(size=(100, 3))
    np.testing.assert_allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    np.testing.assert_allclose(frames.frd_to_flu(frames.flu_to_frd(v)), v)
    # East 1 m, north 2 m, up 3 m is north 2, east 1, down -3.
    np.testing.assert_allclose(frames.enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])


def test_euler_matrix_quaternion_round_trips() -> None:
    rho = RNG.uniform([-1.4, -1.4, -3.1], [1.4, 1.4, 3.1], (500, 3))
    r = frames.euler_to_matrix(rho)
    np.testing.assert_allclose(frames.matrix_to_euler(r), rho, atol=1e-12)
    q = frames.matrix_to_quat_wxyz(r)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.all(q[:, 0] >= 0.0)
    np.testing.assert_allclose(frames.quat_wxyz_to_matrix(q), r, atol=1e-12)
    for one, m in zip(q[:50] * 1.7, r[:50], strict=True):  # one quaternion: the float path
        np.testing.assert_allclose(frames.quat_wxyz_to_matrix(one), m, atol=1e-12)
    for bad in (np.zeros(4), np.array([np.nan, 0.0, 0.0, 1.0])):  # data, not an exception
        with np.errstate(invalid="ignore", divide="ignore"):
            assert np.isnan(frames.quat_wxyz_to_matrix(bad)).all()
    np.testing.assert_allclose(
        frames.quat_ned_to_euler_enu(frames.euler_enu_to_quat_ned(rho)), rho, atol=1e-12
    )


def test_matrix_third_column_is_the_plant_thrust_direction() -> None:
    rho = RNG.uniform(-1.0, 1.0, (50, 3))
    np.testing.assert_allclose(
        frames.euler_to_matrix(rho)[:, :, 2], thrust_direction(rho), atol=1e-14
    )


def test_known_attitudes_in_ned() -> None:
    # Level, nose east (ENU yaw 0) is PX4 yaw +90°: q = [cos 45°, 0, 0, sin 45°].
    q = frames.euler_enu_to_quat_ned(np.array([0.0, 0.0, 0.0]))
    np.testing.assert_allclose(q, [np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], atol=1e-12)
    # Nose north (ENU yaw 90°) is PX4 yaw 0: the identity quaternion.
    q = frames.euler_enu_to_quat_ned(np.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    # Facing north, roll keeps its sign (right wing down in both FLU and FRD), pitch flips
    # (FLU +θ about the left axis is nose down; FRD +θ about the right axis is nose up).
    r_frd = frames.quat_wxyz_to_matrix(
        frames.euler_enu_to_quat_ned(np.array([0.3, 0.2, np.pi / 2]))
    )
    np.testing.assert_allclose(frames.matrix_to_euler(r_frd), [0.3, -0.2, 0.0], atol=1e-12)


def test_thrust_axis_agrees_across_frames() -> None:
    """The commanded attitude of eq. (6), sent as a NED quaternion, puts the body's −z (FRD
    thrust axis) along the ENU thrust direction mapped to NED."""
    u = RNG.normal(size=(20, 3))
    rho_d, _ = attitude_thrust_from_accel(
        u, RNG.uniform(-3, 3, 20), 0.8, 9.8, MappingLimits(tilt_max_rad=1.5, thrust_max_n=1e3)
    )
    q = frames.euler_enu_to_quat_ned(rho_d)
    thrust_axis_ned = -frames.quat_wxyz_to_matrix(q)[:, :, 2]
    np.testing.assert_allclose(
        thrust_axis_ned, frames.enu_to_ned(thrust_direction(rho_d)), atol=1e-12
    )


def test_single_matrix_fast_path_matches_the_batched_one() -> None:
    rho = RNG.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1], (300, 3))
    r = frames.euler_to_matrix(rho)
    batched = frames.matrix_to_quat_wxyz(r)
    for k in range(r.shape[0]):
        np.testing.assert_allclose(frames.matrix_to_quat_wxyz(r[k]), batched[k], atol=1e-12)
    # The four Shepperd branches: rotations of π about x, y and z, and the identity.
    for rot in (
        np.diag([1.0, -1.0, -1.0]),
        np.diag([-1.0, 1.0, -1.0]),
        np.diag([-1.0, -1.0, 1.0]),
        np.eye(3),
    ):
        q = frames.matrix_to_quat_wxyz(rot)
        np.testing.assert_allclose(frames.quat_wxyz_to_matrix(q), rot, atol=1e-12)


def test_the_float_path_of_one_attitude_matches_the_array_path() -> None:
    """The mock decodes each SET_ATTITUDE_TARGET with plain floats: the same Euler angles
    (ENU/FLU, modulo 2π) as the matrix path, for any quaternion, unnormalised too."""
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(500, 4)):
        want = frames.quat_ned_to_euler_enu(q)
        got = np.array(frames.euler_ned_frd_to_enu_flu(*frames.quat_wxyz_to_euler(*q)))
        np.testing.assert_allclose(np.angle(np.exp(1j * (got - want))), 0.0, atol=1e-12)
        assert -np.pi < got[2] <= np.pi
    assert frames.wrap_angle(np.pi) == np.pi and frames.wrap_angle(-np.pi) == np.pi


def test_the_float_path_to_a_quaternion_matches_the_array_path() -> None:
    """The mock encodes attitudes (telemetry, mocap) with plain floats: the same NED/FRD
    Euler angles and the same quaternion (w >= 0) as the matrix path."""
    rng = np.random.default_rng(4)
    limits = np.array([np.pi, 1.5, np.pi])
    for rho in rng.uniform(-limits, limits, (500, 3)):
        want_ned = frames.matrix_to_euler(
            frames.attitude_enu_flu_to_ned_frd(frames.euler_to_matrix(rho))
        )
        got_ned = np.array(frames.euler_enu_flu_to_ned_frd(*rho))
        np.testing.assert_allclose(np.angle(np.exp(1j * (got_ned - want_ned))), 0.0, atol=1e-12)
        np.testing.assert_allclose(frames.euler_to_quat_wxyz(*rho),
                                   frames.matrix_to_quat_wxyz(frames.euler_to_matrix(rho)),
                                   atol=1e-12)  # fmt: skip
        np.testing.assert_allclose(frames.euler_to_quat_wxyz(*got_ned),
                                   frames.euler_enu_to_quat_ned(rho), atol=1e-12)  # fmt: skip


def test_world_to_body_on_floats_is_the_matrix_transpose() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        rho, v = rng.uniform(-3.0, 3.0, 3), rng.normal(size=3)
        got = frames.world_to_body(*rho.tolist(), (v[0], v[1], v[2]))
        np.testing.assert_allclose(got, frames.euler_to_matrix(rho).T @ v, rtol=0, atol=1e-12)


def _ned_angles_of_matrix(r_enu: np.ndarray) -> np.ndarray:
    """The old (matrix) path of the flight app's setpoint and vision sends."""
    return frames.matrix_to_euler(frames.attitude_enu_flu_to_ned_frd(r_enu))


def test_one_attitude_to_ned_frd_on_floats_is_the_matrix_path() -> None:
    """The flight app's attitude setpoint: Euler ENU/FLU → NED/FRD on floats gives the
    matrix path's angles to 1e-12 (yaw modulo 2π), for any angles, beyond the canonical
    ranges too, and takes the matrix path for a non-finite one."""
    rng = np.random.default_rng(11)
    wide = rng.uniform(-7.0, 7.0, (1000, 3))
    tilts = rng.uniform([-0.7, -0.7, -np.pi], [0.7, 0.7, np.pi], (1000, 3))  # as flown
    for rho in np.concatenate([wide, tilts, [[0.0, 0.0, 0.0], [0.3, -0.2, 0.0]]]):
        want = _ned_angles_of_matrix(frames.euler_to_matrix(rho))
        got = np.array(frames.euler_to_ned_frd_euler(*rho.tolist()))
        np.testing.assert_allclose(got[:2], want[:2], rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.angle(np.exp(1j * (got[2] - want[2]))), 0.0, atol=1e-12)
    for bad in ([np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0, -np.inf]):
        with np.errstate(invalid="ignore"):  # (numpy's sin and cos of an infinity)
            got = np.array(frames.euler_to_ned_frd_euler(*bad))
            want = _ned_angles_of_matrix(frames.euler_to_matrix(np.array(bad)))
        np.testing.assert_array_equal(got, want)


def test_one_quaternion_to_ned_frd_euler_on_floats_is_the_matrix_path() -> None:
    """The flight app's vision message: a mocap quaternion (unnormalised too) to NED/FRD
    Euler angles on floats, the matrix path's to 1e-12; a zero one gives NaN as it did."""
    rng = np.random.default_rng(12)
    for q in np.concatenate([rng.normal(size=(2000, 4)), [[1.0, 0.0, 0.0, 0.0]]]):
        want = _ned_angles_of_matrix(frames.quat_wxyz_to_matrix(q))
        got = np.array(frames.quat_wxyz_to_ned_frd_euler(*q.tolist()))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert all(np.isnan(frames.quat_wxyz_to_ned_frd_euler(0.0, 0.0, 0.0, 0.0)))


def test_one_quaternion_to_rows_is_the_matrix() -> None:
    rng = np.random.default_rng(13)
    for q in rng.normal(size=(500, 4)):
        rows = frames.quat_wxyz_to_rows(*q.tolist())
        assert rows is not None
        np.testing.assert_array_equal(np.reshape(rows, (3, 3)), frames.quat_wxyz_to_matrix(q))
        batched = frames.quat_wxyz_to_matrix(q[None])[0]
        np.testing.assert_allclose(np.reshape(rows, (3, 3)), batched, rtol=0, atol=1e-12)
    assert frames.quat_wxyz_to_rows(0.0, 0.0, 0.0, 0.0) is None
    assert frames.quat_wxyz_to_rows(np.nan, 0.0, 0.0, 1.0) is None
