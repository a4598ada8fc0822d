"""The MAVSDK-backed ``Px4`` where it does more than forward a call: asking for OFFBOARD,
and the frame changes of the streamed sends (setpoint, vision).

MAVSDK drops its offboard setpoint whenever a HEARTBEAT that is not OFFBOARD arrives (more
than 3 s after its last start), and ``start()`` then answers NO_SETPOINT_SET. PX4 beats at
1 Hz, so now and then one lands between the app's last setpoint and its request: in a
lockstep rehearsal on a loaded machine two of four drones aborted so. Here MAVSDK's
offboard plugin is replaced by a recorder with scripted answers.
"""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
from mavsdk.asyncio.plugins.mocap import Covariance, VisionPositionEstimate
from mavsdk.asyncio.plugins.offboard import Attitude
from mavsdk.plugins.offboard.offboard import OffboardError, OffboardResult

from comms.payloads import SetpointKind
from flightapp.app.px4 import OFFBOARD_START_TRIES, Px4, Px4Error, Sent, vision_angles
from flightapp.model import frames

R = OffboardResult


class ScriptedOffboard:
    """What ``Px4`` uses of MAVSDK's offboard plugin, answering ``start()`` from a script."""

    def __init__(self, *answers: OffboardResult) -> None:
        self.answers = list(answers)
        self.calls: list[str] = []

    def set_position_ned(self, _: object) -> None:
        self.calls.append("setpoint")

    async def start(self) -> None:
        self.calls.append("start")
        result = self.answers.pop(0)
        if result is not R.SUCCESS:
            raise OffboardError(result, "start()")


def px4_with(offboard: ScriptedOffboard) -> Px4:
    px4 = Px4.__new__(Px4)  # no MAVSDK system: only the offboard path is exercised
    px4.offboard = px4._offboard_now = offboard
    px4.sent = Sent()
    px4._last_setpoint = None
    return px4


async def primed_start(px4: Px4) -> None:
    await px4.position(np.array([1.0, 2.0, 1.5]))
    await px4.start_offboard()


def test_the_setpoint_goes_again_right_before_the_request() -> None:
    offboard = ScriptedOffboard(R.SUCCESS)
    px4 = px4_with(offboard)
    asyncio.run(primed_start(px4))
    assert offboard.calls == ["setpoint", "setpoint", "start"]
    assert px4.sent.setpoint.count == 2  # the step report counts the resend too


def test_a_dropped_setpoint_is_sent_again_and_the_request_retried() -> None:
    offboard = ScriptedOffboard(R.NO_SETPOINT_SET, R.SUCCESS)
    px4 = px4_with(offboard)
    asyncio.run(primed_start(px4))
    assert offboard.calls == ["setpoint", "setpoint", "start", "setpoint", "start"]


def test_a_setpoint_dropped_every_time_is_a_one_line_error() -> None:
    offboard = ScriptedOffboard(*[R.NO_SETPOINT_SET] * OFFBOARD_START_TRIES)
    with pytest.raises(Px4Error, match=r"offboard start: .*NO_SETPOINT_SET"):
        asyncio.run(primed_start(px4_with(offboard)))
    assert offboard.calls.count("start") == OFFBOARD_START_TRIES


def test_a_refusal_is_not_retried() -> None:
    offboard = ScriptedOffboard(R.COMMAND_DENIED)
    with pytest.raises(Px4Error, match=r"offboard start: .*COMMAND_DENIED"):
        asyncio.run(primed_start(px4_with(offboard)))
    assert offboard.calls.count("start") == 1


@pytest.mark.parametrize("yaw_enu_deg", [0.0, 30.0, 90.0, -135.0])
def test_vision_carries_the_mocap_heading_in_ned(yaw_enu_deg: float) -> None:
    """VISION_POSITION_ESTIMATE's angles are FRD body → NED: a heading of ψ from east
    (ENU, counter-clockwise) is 90° − ψ from north. Zeros there, as before, would have
    pinned EKF2's heading to north with EKF2_EV_CTRL's yaw bit set."""
    half = math.radians(yaw_enu_deg) / 2.0
    quat = np.array([math.cos(half), 0.0, 0.0, math.sin(half)])  # FLU → ENU, about z
    roll, pitch, yaw = vision_angles(quat)
    expected = math.remainder(math.radians(90.0 - yaw_enu_deg), math.tau)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12
    assert math.remainder(yaw - expected, math.tau) == pytest.approx(0.0, abs=1e-12)


def test_vision_of_a_tilted_pose_keeps_roll_and_pitch_signs() -> None:
    """Right wing down is a positive roll in both conventions (about the forward axis,
    FLU's left side rising is FRD's right side sinking): +10° about FLU x, nose east,
    is roll +10°, pitch 0, heading 90° from north."""
    half = math.radians(10.0) / 2.0
    roll, pitch, yaw = vision_angles(np.array([math.cos(half), math.sin(half), 0.0, 0.0]))
    assert roll == pytest.approx(math.radians(10.0), abs=1e-12)
    assert pitch == pytest.approx(0.0, abs=1e-12)
    assert yaw == pytest.approx(math.radians(90.0), abs=1e-12)


@pytest.mark.parametrize(
    "quat", [[math.nan, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0], [math.inf, 0.0, 0.0, 0.0]]
)
def test_vision_of_a_pose_without_attitude_has_no_heading(quat: list[float]) -> None:
    assert all(math.isnan(a) for a in vision_angles(np.array(quat)))


class Recorder:
    """MAVSDK's synchronous offboard and mocap plugins as ``Px4`` streams to them."""

    def __init__(self) -> None:
        self.sent: list[object] = []

    def set_attitude(self, command: object) -> None:
        self.sent.append(command)

    def set_vision_position_estimate(self, estimate: object) -> None:
        self.sent.append(estimate)


def streaming_px4() -> tuple[Px4, Recorder]:
    px4 = Px4.__new__(Px4)  # no MAVSDK system: only the streamed sends are exercised
    rec = Recorder()
    px4._offboard_now = px4._mocap_now = rec
    px4.sent = Sent()
    px4._last_setpoint = None
    px4._cov = Covariance([math.nan])
    return px4, rec


def test_the_attitude_setpoint_is_the_matrix_paths() -> None:
    """The setpoint's NED/FRD degrees, worked out on floats, are the old matrix path's
    (``np.degrees(matrix_to_euler(attitude_enu_flu_to_ned_frd(euler_to_matrix(ρ))))``) to
    1e-12 degrees, yaw modulo 360°, over seeded random attitudes; the thrust as before."""
    px4, rec = streaming_px4()
    rng = np.random.default_rng(21)
    rhos = np.concatenate([rng.uniform([-0.7, -0.7, -4.0], [0.7, 0.7, 4.0], (500, 3)),
                           rng.uniform(-7.0, 7.0, (500, 3))])  # fmt: skip
    thrusts = rng.uniform(-0.2, 1.2, len(rhos))
    for rho, thrust in zip(rhos, thrusts, strict=True):
        asyncio.run(px4.attitude(rho, float(thrust)))
        r_ned = frames.attitude_enu_flu_to_ned_frd(frames.euler_to_matrix(rho))
        want = np.degrees(frames.matrix_to_euler(r_ned))
        kind, values = px4.sent.setpoint.kind, px4.sent.setpoint.values
        command = rec.sent[-1]
        assert isinstance(command, Attitude) and kind is SetpointKind.ATTITUDE
        got = np.array(values[:3])
        np.testing.assert_allclose(got[:2], want[:2], rtol=0, atol=1e-12)
        assert abs(math.remainder(got[2] - want[2], 360.0)) < 1e-12
        assert (command.roll_deg, command.pitch_deg, command.yaw_deg) == values[:3]
        assert values[3] == float(np.float32(min(max(thrust, 0.0), 1.0)))
    assert px4.sent.setpoint.count == len(rhos)


def test_the_vision_message_is_the_matrix_paths() -> None:
    """VISION_POSITION_ESTIMATE's position (NED) and angles, on floats, are the old numpy
    path's (``enu_to_ned``; ``matrix_to_euler`` of the quaternion's NED/FRD matrix) to 1e-12."""
    px4, rec = streaming_px4()
    rng = np.random.default_rng(22)
    for k in range(1000):
        pos, quat = rng.normal(scale=3.0, size=3), rng.normal(size=4)
        asyncio.run(px4.send_vision(pos, quat, 1000 + k))
        estimate = rec.sent[-1]
        assert isinstance(estimate, VisionPositionEstimate) and estimate.time_usec == 1000 + k
        p = estimate.position_body
        np.testing.assert_array_equal([p.x_m, p.y_m, p.z_m], frames.enu_to_ned(pos))
        r_ned = frames.attitude_enu_flu_to_ned_frd(frames.quat_wxyz_to_matrix(quat))
        a = estimate.angle_body
        np.testing.assert_allclose([a.roll_rad, a.pitch_rad, a.yaw_rad],
                                   frames.matrix_to_euler(r_ned), rtol=0, atol=1e-12)  # fmt: skip
    assert px4.sent.visions == 1000


class ScriptedTelemetry:
    """What ``Px4.stream_imu`` uses of MAVSDK's telemetry: the async wrapper's rate request
    and its synchronous plugin, whose subscriptions the test calls from a thread of its own,
    as MAVSDK calls them from its."""

    def __init__(self) -> None:
        self._plugin = self
        self.callbacks: dict[int, object] = {}
        self.unsubscribed: list[int] = []

    async def set_rate_imu(self, rate_hz: float) -> None:
        self.rate_hz = rate_hz

    def subscribe_imu(self, callback: object) -> int:
        handle = len(self.callbacks) + 1
        self.callbacks[handle] = callback
        return handle

    def unsubscribe_imu(self, handle: int) -> None:
        self.unsubscribed.append(handle)


def _imu(t_us: int, k: float) -> object:
    from mavsdk.plugins.telemetry.telemetry import AccelerationFrd, AngularVelocityFrd, Imu

    return Imu(
        AccelerationFrd(0.1 * k, 0.2 * k, -9.8), AngularVelocityFrd(0.01 * k, -0.02, 0.03),
        None, 20.0, t_us,
    )  # fmt: skip


def test_stream_imu_hands_each_sample_over_on_mavsdks_thread_until_cancelled() -> None:
    """No asyncio hop per sample: ``on_sample`` runs on the thread MAVSDK calls from, with
    the sample in FRD as ``imu_samples`` yields it; cancelling unsubscribes."""
    import threading

    telemetry = ScriptedTelemetry()
    px4 = Px4.__new__(Px4)  # no MAVSDK system: only the IMU subscription is exercised
    px4.telemetry = telemetry  # type: ignore[assignment]
    seen: list[tuple[int, object]] = []

    async def run() -> int:
        task = asyncio.create_task(
            px4.stream_imu(200.0, lambda s: seen.append((threading.get_ident(), s)))
        )
        while not telemetry.callbacks:
            await asyncio.sleep(0)
        ((handle, callback),) = telemetry.callbacks.items()
        feeder = threading.Thread(
            target=lambda: [callback(_imu(1000 * k, k), None) for k in range(5)]  # type: ignore[operator]
        )
        feeder.start()
        feeder.join()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return handle

    handle = asyncio.run(run())
    assert telemetry.rate_hz == 200.0 and telemetry.unsubscribed == [handle]
    assert len(seen) == 5 and all(tid != threading.get_ident() for tid, _ in seen)
    readings = [s for _, s in seen]
    assert [r.timestamp_us for r in readings] == [0, 1000, 2000, 3000, 4000]  # type: ignore[attr-defined]
    assert readings[2].accel_frd_m_s2 == (0.2, 0.4, -9.8)  # type: ignore[attr-defined]
    assert readings[2].gyro_frd_rad_s == (0.02, -0.02, 0.03)  # type: ignore[attr-defined]
