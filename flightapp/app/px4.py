"""PX4 through MAVSDK (native 4.x): connect with timeouts and retries, a latest-value cache
of the telemetry the app needs, and the few commands it sends.

:class:`Autopilot` is what the flight app needs of PX4; :class:`Px4` is its MAVSDK
implementation, and the tests fly the app against an in-process fake of the same shape.
Every implementation keeps :class:`Sent`, what it has sent as offboard setpoints and vision,
which the lockstep step report carries (``comms.payloads.StepDone``).

Facts this relies on are in ``docs/mavsdk.md``: ``udpin://`` URLs, discovery on the first
HEARTBEAT, offboard setpoints re-sent by MAVSDK at 20 Hz (so the app keeps its own loop
watchdog), and ``destroy()`` hanging while a command awaits its ack (so :meth:`close`
runs only when no command is pending).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mocap import (
    AngleBody,
    Covariance,
    MocapAsync,
    PositionBody,
    VisionPositionEstimate,
)
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState, TelemetryAsync
from mavsdk.plugins.offboard.offboard import OffboardError, OffboardResult
from numpy.typing import NDArray

from comms.payloads import Px4Flags, SetpointKind, SetpointMark, px4_flags_of
from flightapp.app.aio import unless_stopped
from flightapp.model import frames

Array = NDArray[np.float64]
Quad = tuple[float, float, float, float]
log = logging.getLogger(__name__)
OFFBOARD_START_TRIES = 3  # start() answered NO_SETPOINT_SET: the setpoint again, then retry


class Px4Error(RuntimeError):
    """A PX4 connection or command failure, with a one-line message; ``cause`` is what
    MAVSDK raised, if anything (kept off the traceback, for the caller to inspect)."""

    def __init__(self, message: str, cause: Exception | None = None) -> None:
        super().__init__(message)
        self.cause = cause


class ConnectStoppedError(Px4Error):
    """SIGINT/SIGTERM while still looking for PX4: nothing to make safe."""


_ARMED, _OFFBOARD = int(Px4Flags.ARMED), int(Px4Flags.OFFBOARD)
_LOCAL_POSITION, _ARMABLE = int(Px4Flags.LOCAL_POSITION), int(Px4Flags.ARMABLE)
_ON_GROUND = int(Px4Flags.ON_GROUND)


@dataclass
class Px4State:
    """Latest telemetry (updated by :meth:`Px4.run_telemetry`)."""

    armed: bool = False
    landed: LandedState = LandedState.UNKNOWN
    mode: FlightMode = FlightMode.UNKNOWN
    local_position_ok: bool = False
    armable: bool = False
    connected: bool = False
    heard: set[str] = field(default_factory=set)  # the streams that have reported

    def flags(self) -> tuple[Px4Flags, Px4Flags]:
        """What the app decides on, as :class:`~comms.payloads.Px4Flags`, and which of
        them it has heard of yet (the lockstep step contract compares them with the
        world's report)."""
        # On ints, one enum per result at the end: the lockstep step contract asks this
        # several times per step, and every ``|`` of two flags builds an enum member.
        value = known = 0
        heard = self.heard
        if "armed" in heard and "mode" in heard:
            known |= _ARMED | _OFFBOARD
            value |= (_ARMED if self.armed else 0) | (
                _OFFBOARD if self.mode == FlightMode.OFFBOARD else 0
            )
        if "health" in heard:
            known |= _LOCAL_POSITION | _ARMABLE
            value |= (_LOCAL_POSITION if self.local_position_ok else 0) | (
                _ARMABLE if self.armable else 0
            )
        if "landed" in heard:
            known |= _ON_GROUND
            value |= _ON_GROUND if self.landed == LandedState.ON_GROUND else 0
        return px4_flags_of(value), px4_flags_of(known)


Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class ImuReading:
    """One HIGHRES_IMU sample: PX4's boot-time stamp, body FRD specific force and rate, as
    plain floats (200 a second, where numpy 3-vectors cost more to build than to use)."""

    timestamp_us: int
    accel_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3


@dataclass
class Sent:
    """What the app has sent PX4 so far (counted when the call is made)."""

    setpoint: SetpointMark = field(default_factory=SetpointMark)
    visions: int = 0

    def mark(self, kind: SetpointKind, values: tuple[float, float, float, float]) -> None:
        self.setpoint = SetpointMark(self.setpoint.count + 1, kind, values)


class Autopilot(Protocol):
    """What the flight app needs of PX4. Commands raise :class:`Px4Error` with one line."""

    state: Px4State
    sent: Sent

    async def run_telemetry(self) -> None: ...
    def imu_samples(self, rate_hz: float) -> AsyncIterator[ImuReading]: ...
    async def stream_imu(self, rate_hz: float, on_sample: Callable[[ImuReading], None]) -> None:
        """Call ``on_sample`` (from any thread) with each IMU sample until cancelled; raises
        what would end :meth:`imu_samples`."""
    async def send_vision(self, pos_enu: Array, quat_wxyz: Array, time_usec: int) -> None: ...
    async def attitude(self, rho_enu: Array, thrust_frac: float) -> None: ...
    async def position(self, pos_enu: Array, yaw_enu_rad: float = 0.0) -> None: ...
    async def arm(self) -> None: ...
    async def disarm(self) -> None: ...
    async def takeoff(self, altitude_m: float) -> None: ...
    async def start_offboard(self) -> None: ...
    async def hold(self) -> None: ...
    async def land(self) -> None: ...


Connect = Callable[[asyncio.Event], AbstractAsyncContextManager[Autopilot]]


def vision_angles(quat_wxyz: Array) -> tuple[float, float, float]:
    """Roll, pitch, yaw (rad) of FRD body → NED for VISION_POSITION_ESTIMATE, from a mocap
    quaternion (FLU body → ENU, w x y z); NaN for one that is not a finite, non-zero
    quaternion."""
    w, x, y, z = quat_wxyz.tolist()  # floats: 50 a second, where the matrix path cost 10×
    finite = math.isfinite(w) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)
    if not (finite and w * w + x * x + y * y + z * z > 1e-12):
        return math.nan, math.nan, math.nan
    return frames.quat_wxyz_to_ned_frd_euler(w, x, y, z)


class Px4:
    def __init__(self, sdk: Mavsdk, system: Any) -> None:
        self.sdk = sdk
        self.system = system
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.offboard = OffboardAsync(system)
        self.mocap = MocapAsync(system)
        # The streamed sends (setpoints at 100 Hz, vision at the mocap rate) go to the
        # wrappers' synchronous plugins: MAVSDK only queues the message and returns, so a
        # trip through the executor (a thread hand-off and a loop wake-up each, 300 a
        # second) buys nothing. Commands, which wait for PX4's answer, keep the executor.
        self._offboard_now = self.offboard._plugin
        self._mocap_now = self.mocap._plugin
        self._last_setpoint: tuple[SetpointKind, Quad, Callable[[Any], object], Any] | None
        self._last_setpoint = None
        self.state = Px4State(connected=True)
        self.sent = Sent()
        self._cov = Covariance([math.nan])

    @staticmethod
    @contextlib.asynccontextmanager
    async def connect(
        url: str, timeout_s: float, attempts: int, stop: asyncio.Event | None = None
    ) -> AsyncIterator[Px4]:
        """Discover the autopilot at ``url``; :class:`Px4Error` after ``attempts`` tries,
        :class:`ConnectStoppedError` as soon as ``stop`` is set."""
        stop = stop or asyncio.Event()
        cfg = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        async with Mavsdk(cfg) as sdk:
            try:
                await sdk.add_any_connection(url)
            except Exception as exc:
                raise Px4Error(f"cannot open {url}: {exc}") from None
            system = None
            for attempt in range(1, attempts + 1):
                system = await unless_stopped(
                    stop,
                    sdk.first_autopilot(timeout_s=timeout_s),
                    ConnectStoppedError("stopped while connecting to PX4"),
                )
                if system is not None:
                    break
                log.warning("no autopilot on %s after %.0f s (try %d/%d)", url, timeout_s,
                            attempt, attempts)  # fmt: skip
            if system is None:
                raise Px4Error(f"no PX4 heartbeat on {url} after {attempts} × {timeout_s:.0f} s")
            yield Px4(sdk, system)

    # --- telemetry ------------------------------------------------------------------------

    async def run_telemetry(self) -> None:
        """Keep :attr:`state` current (one task per stream, all in this coroutine)."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._follow(self.telemetry.subscribe_armed(), "armed"))
            tg.create_task(self._follow(self.telemetry.subscribe_landed_state(), "landed"))
            tg.create_task(self._follow(self.telemetry.subscribe_flight_mode(), "mode"))
            tg.create_task(self._follow_health())

    async def _follow(self, stream: Any, field: str) -> None:
        async with contextlib.aclosing(stream) as updates:
            async for value in updates:
                setattr(self.state, field, value)
                self.state.heard.add(field)

    async def _follow_health(self) -> None:
        async with contextlib.aclosing(self.telemetry.subscribe_health()) as updates:
            async for h in updates:
                self.state.local_position_ok = bool(h.is_local_position_ok)
                self.state.armable = bool(h.is_armable)
                self.state.heard.add("health")

    @staticmethod
    def _reading(s: Any) -> ImuReading:
        """MAVSDK's ``Imu`` as the app's reading (FRD, plain floats)."""
        a, g = s.acceleration_frd, s.angular_velocity_frd
        return ImuReading(
            int(s.timestamp_us),
            (a.forward_m_s2, a.right_m_s2, a.down_m_s2),
            (g.forward_rad_s, g.right_rad_s, g.down_rad_s),
        )

    async def imu_samples(self, rate_hz: float) -> AsyncIterator[ImuReading]:
        """HIGHRES_IMU samples (FRD) as MAVSDK delivers them."""
        with contextlib.suppress(Exception):  # not every autopilot accepts a rate request
            await self.telemetry.set_rate_imu(rate_hz)
        async with contextlib.aclosing(self.telemetry.subscribe_imu()) as samples:
            async for s in samples:
                yield self._reading(s)

    async def stream_imu(self, rate_hz: float, on_sample: Callable[[ImuReading], None]) -> None:
        """The same samples handed to ``on_sample`` on MAVSDK's thread, with no hop into
        asyncio each: MAVSDK's async subscription wakes the loop and a task for every sample
        (about 160 µs of the loop thread's CPU at reference, 200 a second), where the app
        takes them once a period from its :class:`comms.bridge.Inbox`."""
        with contextlib.suppress(Exception):  # not every autopilot accepts a rate request
            await self.telemetry.set_rate_imu(rate_hz)

        reading = self._reading

        def callback(s: Any, _user_data: Any) -> None:
            on_sample(reading(s))

        plugin = self.telemetry._plugin
        handle = plugin.subscribe_imu(callback)
        try:
            await asyncio.Future()  # until cancelled
        finally:
            plugin.unsubscribe_imu(handle)

    # --- commands -------------------------------------------------------------------------

    async def send_vision(self, pos_enu: Array, quat_wxyz: Array, time_usec: int) -> None:
        """Mocap into PX4's estimator (VISION_POSITION_ESTIMATE): the position in local NED
        and the attitude (FRD body → NED) as roll, pitch, yaw in rad, which EKF2 fuses as
        the heading when ``EKF2_EV_CTRL`` has its yaw bit (zeros there would pin the heading
        to north). A pose without a valid attitude sends NaN angles (no heading)."""
        east, north, up = pos_enu.tolist()  # frames.enu_to_ned on floats
        n, e, d = north, east, -up
        estimate = VisionPositionEstimate(
            time_usec, PositionBody(n, e, d), AngleBody(*vision_angles(quat_wxyz)), self._cov
        )
        self.sent.visions += 1
        self._mocap_now.set_vision_position_estimate(estimate)

    async def attitude(self, rho_enu: Array, thrust_frac: float) -> None:
        """Offboard attitude + thrust: ENU/FLU Euler → NED/FRD degrees for MAVSDK."""
        roll, pitch, yaw = frames.euler_to_ned_frd_euler(*rho_enu.tolist())
        thrust = min(max(thrust_frac, 0.0), 1.0)
        values = (
            math.degrees(roll), math.degrees(pitch), math.degrees(yaw), float(np.float32(thrust))
        )
        command = Attitude(*values[:3], thrust)
        self._setpoint(SetpointKind.ATTITUDE, values, self._offboard_now.set_attitude, command)

    async def position(self, pos_enu: Array, yaw_enu_rad: float = 0.0) -> None:
        """Offboard position setpoint (PX4's own position controller flies to it)."""
        n, e, d = (float(v) for v in frames.enu_to_ned(pos_enu))
        yaw_ned_deg = math.degrees(math.pi / 2 - yaw_enu_rad)
        command = PositionNedYaw(n, e, d, yaw_ned_deg)
        values = (n, e, d, yaw_ned_deg)
        self._setpoint(SetpointKind.POSITION, values, self._offboard_now.set_position_ned, command)

    def _setpoint(
        self, kind: SetpointKind, values: Quad, send: Callable[[Any], object], command: Any
    ) -> None:
        self.sent.mark(kind, values)
        send(command)
        self._last_setpoint = (kind, values, send, command)

    async def arm(self) -> None:
        await self.command("arm", self.action.arm)

    async def disarm(self) -> None:
        await self.command("disarm", self.action.disarm)

    async def takeoff(self, altitude_m: float) -> None:
        await self.command(
            "takeoff altitude", lambda: self.action.set_takeoff_altitude(float(altitude_m))
        )
        await self.command("takeoff", self.action.takeoff)

    async def start_offboard(self) -> None:
        """OFFBOARD, with the last setpoint sent again just before the request.

        MAVSDK forgets the setpoint (stops its 20 Hz resend) whenever a HEARTBEAT that is not
        OFFBOARD arrives later than 3 s after its last start(), so a PX4 heartbeat between
        the last setpoint and this request makes start() answer NO_SETPOINT_SET
        (``docs/mavsdk.md``). Sending the setpoint right before shrinks that window to the
        request's own trip; should a heartbeat land in it all the same, the setpoint goes
        again and the request is retried."""
        for attempt in range(1, OFFBOARD_START_TRIES + 1):
            if self._last_setpoint is not None:
                self._setpoint(*self._last_setpoint)
            try:
                await self.command("offboard start", self.offboard.start)
                return
            except Px4Error as exc:
                dropped = (
                    isinstance(exc.cause, OffboardError)
                    and exc.cause.result == OffboardResult.NO_SETPOINT_SET
                )
                if not dropped or attempt == OFFBOARD_START_TRIES:
                    raise
            log.warning("offboard start: MAVSDK had dropped the setpoint (a heartbeat came "
                        "between); sending it again (try %d/%d)", attempt + 1,
                        OFFBOARD_START_TRIES)  # fmt: skip

    async def hold(self) -> None:
        await self.command("hold", self.action.hold)

    async def land(self) -> None:
        await self.command("land", self.action.land)

    async def command(self, what: str, call: Callable[[], Any], timeout_s: float = 5.0) -> None:
        """Run one MAVSDK command; :class:`Px4Error` naming ``what`` if it fails."""
        try:
            await asyncio.wait_for(call(), timeout_s)
        except TimeoutError:
            raise Px4Error(f"{what}: no answer from PX4 within {timeout_s:.0f} s") from None
        except Exception as exc:
            raise Px4Error(f"{what}: {exc}", cause=exc) from None
