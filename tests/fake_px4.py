"""An in-process PX4 for the flight app's life-cycle tests, on the event loop's clock.

:class:`FakePx4` implements :class:`flightapp.app.px4.Autopilot` without MAVLink, UDP or
MAVSDK: the mock's pure pieces do the work. :class:`~mock_px4.autopilot.FlightLogic`
decides (modes, arming, takeoff, landing detection, auto-disarm, failsafes),
:class:`~mock_px4.vehicle.MockVehicle` flies, :class:`~mock_px4.sensors.Imu` samples. One
asyncio task steps the physics on ``loop.time()``, so on a
:class:`~flightapp.app.simloop.SimTimeLoop` with ``autojump`` a whole flight runs in
simulated seconds. It also plays the lab's motion capture: every ``1 / mocap_hz`` it hands
the true pose (``comms.payloads`` bytes, as the Zenoh bridge would) to :attr:`on_mocap`
as a loop callback (``loop.call_soon``), which is what the app's ``ThreadBridge`` does.

As in :mod:`mock_px4.endpoint`, PX4's own position estimate runs on the vision the app
sends (:meth:`FakePx4.send_vision`) and, between samples, on the true acceleration; PX4
has a local position (and may arm) only while that vision is fresh. MAVSDK's 20 Hz re-send
of the last offboard setpoint is modelled on the loop's clock. Telemetry
(:attr:`FakePx4.state`) is refreshed only while a :meth:`FakePx4.run_telemetry` runs, as
MAVSDK's subscriptions are.

Faults (attributes, settable at any time): :attr:`refuse` (a command answered with a
MAV_RESULT other than ACCEPTED: :class:`Px4Error` ``"<what>: <RESULT>"``), :attr:`silent`
(a command never answered: it awaits forever, or raises after :attr:`command_timeout_s`
as ``Px4.command`` does), :attr:`ignore` (accepted but without effect),
:attr:`link_down` (the MAVLink link is cut both ways: no IMU, telemetry frozen, setpoints
and vision lost, commands unanswered; PX4's own failsafes act), :attr:`imu_stopped` (only
the IMU stream goes quiet), :attr:`imu_error` (the IMU stream raises),
:attr:`vision_error` (``send_vision`` raises), :attr:`mocap_on` (False: the motion
capture sees nothing).

:func:`connect` yields a fake the way ``Px4.connect`` yields a ``Px4``;
:func:`unreachable` fails like ``Px4.connect`` with no autopilot, and
:func:`connect_until_stopped` looks for PX4 until the stop event.

The physics and the attitude loop run at 200 Hz by default (the mock: 500 and 250 Hz), so
that the 200 Hz IMU and the 100 Hz mocap fall on physics ticks and a flight costs 2.5×
less CPU; :attr:`on_command` lets a test act at the instant a command goes out.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import AsyncIterator, Callable, Iterable, Mapping
from dataclasses import replace

import numpy as np
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState
from numpy.typing import NDArray

from comms import keys, payloads
from comms.payloads import MocapPose, SetpointKind
from flightapp.app.aio import unless_stopped
from flightapp.app.px4 import (
    Autopilot,
    Connect,
    ConnectStoppedError,
    ImuReading,
    Px4Error,
    Px4State,
    Sent,
)
from flightapp.config import Scenario
from flightapp.model import frames
from mock_px4.autopilot import FlightLogic, GuidanceKind, MavResult, Mode, OffboardSetpoint
from mock_px4.autopilot import LandedState as MockLanded
from mock_px4.estimator import VisionEstimator
from mock_px4.sensors import Imu, ImuModel
from mock_px4.vehicle import MockVehicle, MockVehicleConfig, attitude_law

Array = NDArray[np.float64]
MocapSink = Callable[[bytes, str, float], None]
log = logging.getLogger(__name__)

MODES = {
    Mode.POSCTL: FlightMode.POSCTL,
    Mode.AUTO_TAKEOFF: FlightMode.TAKEOFF,
    Mode.AUTO_LOITER: FlightMode.HOLD,
    Mode.AUTO_LAND: FlightMode.LAND,
    Mode.OFFBOARD: FlightMode.OFFBOARD,
}
LANDED = {
    MockLanded.ON_GROUND: LandedState.ON_GROUND,
    MockLanded.IN_AIR: LandedState.IN_AIR,
    MockLanded.TAKEOFF: LandedState.TAKING_OFF,
    MockLanded.LANDING: LandedState.LANDING,
}
WAKE_S = 0.005  # the physics task catches up with the loop's clock this often
MAVSDK_RESEND_S = 0.05  # MAVSDK re-sends the last offboard setpoint at 20 Hz
AT_REST_THRUST_N = 1e-6


class FakePx4:
    """One vehicle, PX4-like, stepped on the running loop's clock (see the module doc)."""

    def __init__(
        self,
        scenario: Scenario,
        drone_id: int = 1,
        start_m: Iterable[float] = (0.0, 0.0, 0.0),
        swarm: str = "lab",
        *,
        params: Mapping[str, float] | None = None,
        seed: int = 0,
        physics_hz: int = 200,
        attitude_hz: int = 200,
        imu_hz: float = 200.0,
        mocap_hz: float = 100.0,
        mocap_noise_m: float = 0.001,
        command_latency_s: float = 0.01,
        command_timeout_s: float | None = None,
        telemetry_period_s: float = 0.05,
    ) -> None:
        v = scenario.vehicle
        config = MockVehicleConfig(
            physics_hz=physics_hz,
            attitude_hz=attitude_hz,
            motor_time_constant_s=v.motor_time_constant_s,
        )
        self.vehicle = MockVehicle(v, attitude_law(scenario, "fntsmc"), config)
        self.vehicle.x[0, 0:3] = np.asarray(tuple(start_m), dtype=np.float64)
        self.logic = FlightLogic()
        self.logic.set_param("MPC_THR_HOVER", min(max(v.hover_thrust_n / v.thrust_max_n, 0.1), 0.8))
        for name, value in (params or {}).items():
            if not self.logic.set_param(name, value):
                raise ValueError(f"PX4 parameter {name} = {value}: unknown or out of range")
        self.rng = np.random.default_rng(seed)
        self.imu = Imu(ImuModel(), self.rng, v.gravity_m_s2)
        self.drone_id = drone_id
        self.mocap_key = keys.mocap_key(swarm, drone_id)
        self.imu_hz = imu_hz
        self.mocap_hz = mocap_hz
        self.mocap_noise_m = mocap_noise_m
        self.command_latency_s = command_latency_s
        self.command_timeout_s = command_timeout_s
        self.telemetry_period_s = telemetry_period_s
        # The Autopilot protocol.
        self.state = Px4State(connected=True)
        self.sent = Sent()
        # Where the motion capture goes (the app's _on_mocap), and the fault knobs.
        self.on_mocap: MocapSink | None = None
        self.on_command: Callable[[str], None] | None = None  # told of each command sent
        self.mocap_on = True
        self.mocap_offset_m = np.zeros(3)  # added to every pose (a mocap that jumped)
        self.refuse: dict[str, MavResult] = {}
        self.silent: set[str] = set()
        self.ignore: set[str] = set()
        self.link_down = False
        self.imu_stopped = False
        self.imu_error: BaseException | None = None
        self.vision_error: BaseException | None = None
        # What happened, for the tests: (mock time, command, outcome), the highest point,
        # the true position at 20 Hz.
        self.commands: list[tuple[float, str, str]] = []
        self.max_z_m = float(self.vehicle.pos[2])
        self.track: list[Array] = []
        self.connected = False
        # PX4's estimate (from vision), its clock, and the sensor schedule.
        self.estimator = VisionEstimator()  # as the mock's firmware estimates
        self._boot_s = 0.0
        self._ticks = 0
        self._imu_next_s = 0.0
        self._imu_prev = (0.0, self.vehicle.vel)
        self._accel = np.zeros(3)
        self._mocap_next_s = 0.0
        self._mocap_seq = 0
        self._imu_queues: list[asyncio.Queue[ImuReading]] = []
        self._setpoint: OffboardSetpoint | None = None
        self._setpoint_s = -math.inf
        self._physics: asyncio.Task[None] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        """Boot: mock time 0 is now on the running loop's clock; the physics task starts."""
        self._loop = asyncio.get_running_loop()
        self._boot_s = self._loop.time()
        self.connected = True
        self._physics = self._loop.create_task(self._run_physics(), name="fake-px4-physics")

    async def stop(self) -> None:
        self.connected = False
        if self._physics is not None:
            self._physics.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._physics
            self._physics = None

    @property
    def now(self) -> float:
        """Mock time: seconds since :meth:`start` on the loop's clock (PX4's boot time)."""
        assert self._loop is not None, "FakePx4.start() first"
        return self._loop.time() - self._boot_s

    # --- physics and sensors --------------------------------------------------------------

    async def _run_physics(self) -> None:
        h = self.vehicle.h
        while True:
            due = math.floor(self.now / h + 1e-6)
            while self._ticks < due:
                self._tick(h)
            await asyncio.sleep(WAKE_S)

    def _tick(self, h: float) -> None:
        """One physics period: commander, MAVSDK's re-send, inner loops and plant, PX4's
        estimate; then the sensors due at the period's end."""
        t = self._ticks * h
        est = self._est_or_zero()
        self.logic.update(t, est, self.est_vel)
        resend = self.connected and not self.link_down and t - self._setpoint_s >= MAVSDK_RESEND_S
        if self._setpoint is not None and resend:
            self._offer(replace(self._setpoint, time_s=t))
        guidance = self.logic.guidance(t)
        vel_before = self.vehicle.vel
        if guidance.kind is GuidanceKind.MOTORS_OFF and self._at_rest():
            self._accel = np.zeros(3)  # on the floor, motors off: nothing moves
        else:
            self.vehicle.step(guidance, est, self.est_vel)
            self._accel = (self.vehicle.vel - vel_before) / h
        self.estimator.predict(self._accel, h)  # between vision samples, on the IMU
        self.max_z_m = max(self.max_z_m, float(self.vehicle.x[0, 2]))
        if self._ticks % round(0.05 / h) == 0:
            self.track.append(self.vehicle.pos)
        self._ticks += 1
        self._sample(self._ticks * h)

    def _at_rest(self) -> bool:
        v = self.vehicle
        if not (v.on_ground and v.thrust_n[0] < AT_REST_THRUST_N):
            return False
        return not (np.any(v.x[0, 3:6]) or np.any(v.x[0, 9:12]))

    def _sample(self, t: float) -> None:
        if t + 1e-9 >= self._imu_next_s:
            period = 1.0 / self.imu_hz
            self._imu_next_s = max(self._imu_next_s + period, t - period)
            reading = self._imu_reading(t)
            if not (self.imu_stopped or self.link_down):
                for queue in self._imu_queues:
                    queue.put_nowait(reading)
        if t + 1e-9 >= self._mocap_next_s:
            self._mocap_next_s = max(self._mocap_next_s + 1.0 / self.mocap_hz, t)
            if self.mocap_on and self.on_mocap is not None:
                self._send_mocap(t)

    def _imu_reading(self, t: float) -> ImuReading:
        """A HIGHRES_IMU sample: the mean acceleration since the last one (Δv / Δt), FRD."""
        x = self.vehicle.x[0]
        t_prev, v_prev = self._imu_prev
        dt = t - t_prev
        accel = (x[3:6] - v_prev) / dt if 0.0 < dt < 0.1 else self._accel
        self._imu_prev = (t, x[3:6].copy())
        s = self.imu.sample(t, x[6:9], x[9:12], accel, 1.0)
        return ImuReading(
            round(t * 1e6), frames.flu_to_frd(s.accel_flu_m_s2), frames.flu_to_frd(s.gyro_flu_rad_s)
        )

    def _send_mocap(self, t: float) -> None:
        """The true pose (1 mm noise) as the lab's mocap bridge publishes it, handed to the
        app's handler as a loop callback (so a handler that raises reaches the loop's
        exception handler, as it would from Zenoh)."""
        assert self._loop is not None and self.on_mocap is not None
        x = self.vehicle.x[0]
        pos = x[0:3] + self.mocap_offset_m + self.mocap_noise_m * self.rng.standard_normal(3)
        quat = frames.matrix_to_quat_wxyz(frames.euler_to_matrix(x[6:9]))
        t_capture = self._boot_s + t
        pose = MocapPose(self.drone_id, t_capture, pos, quat)
        data = payloads.encode(pose, payloads.MOCAP_SENDER, self._mocap_seq, self._loop.time())
        self._mocap_seq = (self._mocap_seq + 1) & 0xFFFFFFFF
        self._loop.call_soon(self.on_mocap, data, self.mocap_key, self._loop.time())

    def _est_or_zero(self) -> Array:
        return self.estimator.pos_or_zero()

    @property
    def est_pos(self) -> Array:
        return self.estimator.pos

    @property
    def est_vel(self) -> Array:
        return self.estimator.vel

    def _fuse_vision(self, pos: Array, now: float) -> None:
        """One vision sample into PX4's estimate, as the mock's firmware fuses it."""
        if self.estimator.fuse(pos, now, self.logic.position_valid(now)).accepted:
            self.logic.vision_received(now)

    def _offer(self, sp: OffboardSetpoint) -> None:
        self.logic.offboard_setpoint(sp)
        self._setpoint, self._setpoint_s = sp, sp.time_s

    # --- the Autopilot protocol: telemetry ----------------------------------------------------

    async def run_telemetry(self) -> None:
        """Keep :attr:`state` current (MAVSDK's subscriptions), until cancelled."""
        while True:
            if not self.link_down:
                self.refresh_state()
            await asyncio.sleep(self.telemetry_period_s)

    def refresh_state(self) -> None:
        now, logic = self.now, self.logic
        self.state.armed = logic.armed
        self.state.landed = LANDED[logic.landed]
        self.state.mode = MODES[logic.mode]
        self.state.local_position_ok = logic.position_valid(now)
        self.state.armable = logic.can_arm(now)
        self.state.connected = self.connected

    async def imu_samples(self, rate_hz: float) -> AsyncIterator[ImuReading]:
        """The IMU at ``rate_hz``; quiet while :attr:`imu_stopped` or :attr:`link_down`, raising
        :attr:`imu_error` once it is set."""
        self.imu_hz = rate_hz
        queue: asyncio.Queue[ImuReading] = asyncio.Queue()
        self._imu_queues.append(queue)
        try:
            while True:
                reading = await queue.get()
                if self.imu_error is not None:
                    raise self.imu_error
                yield reading
        finally:
            self._imu_queues.remove(queue)

    async def stream_imu(self, rate_hz: float, on_sample: Callable[[ImuReading], None]) -> None:
        """:meth:`imu_samples` handed to ``on_sample`` (on the loop's thread here)."""
        async for reading in self.imu_samples(rate_hz):
            on_sample(reading)

    # --- the Autopilot protocol: setpoints and vision -----------------------------------------

    async def send_vision(self, pos_enu: Array, quat_wxyz: Array, time_usec: int) -> None:
        if self.vision_error is not None:
            raise self.vision_error
        self.sent.visions += 1
        if not self.link_down:
            self._fuse_vision(np.asarray(pos_enu, dtype=np.float64), self.now)

    async def attitude(self, rho_enu: Array, thrust_frac: float) -> None:
        """As ``Px4.attitude`` marks it; PX4 gets what the mock reads off the wire (the
        NED/FRD quaternion back to ENU/FLU Euler, a float32 thrust in [0, 1])."""
        r_ned = frames.attitude_enu_flu_to_ned_frd(frames.euler_to_matrix(rho_enu))
        roll, pitch, yaw = np.degrees(frames.matrix_to_euler(r_ned))
        thrust = float(np.float32(min(max(thrust_frac, 0.0), 1.0)))
        self.sent.mark(SetpointKind.ATTITUDE, (float(roll), float(pitch), float(yaw), thrust))
        if self.link_down:
            return
        rho = frames.quat_ned_to_euler_enu(frames.matrix_to_quat_wxyz(r_ned))
        self._offer(OffboardSetpoint(self.now, GuidanceKind.ATTITUDE, rho, thrust))

    async def position(self, pos_enu: Array, yaw_enu_rad: float = 0.0) -> None:
        n, e, d = (float(v) for v in frames.enu_to_ned(pos_enu))
        self.sent.mark(SetpointKind.POSITION, (n, e, d, math.degrees(math.pi / 2 - yaw_enu_rad)))
        if self.link_down:
            return
        pos = np.asarray(pos_enu, dtype=np.float64).copy()
        self._offer(OffboardSetpoint(self.now, GuidanceKind.POSITION, pos=pos, vel=np.zeros(3)))

    # --- the Autopilot protocol: commands ------------------------------------------------------

    async def arm(self) -> None:
        await self._command("arm", lambda now: self.logic.command_arm(now, True))

    async def disarm(self) -> None:
        await self._command("disarm", lambda now: self.logic.command_arm(now, False))

    async def takeoff(self, altitude_m: float) -> None:
        def set_altitude(now: float) -> MavResult:
            ok = self.logic.set_param("MIS_TAKEOFF_ALT", float(altitude_m))
            return MavResult.ACCEPTED if ok else MavResult.DENIED

        await self._command("takeoff altitude", set_altitude)
        await self._command(
            "takeoff", lambda now: self.logic.command_takeoff(now, self._est_or_zero(), None)
        )

    async def start_offboard(self) -> None:
        await self._command(
            "offboard start",
            lambda now: self.logic.command_set_mode(now, Mode.OFFBOARD, self._est_or_zero()),
        )

    async def hold(self) -> None:
        await self._command(
            "hold",
            lambda now: self.logic.command_set_mode(now, Mode.AUTO_LOITER, self._est_or_zero()),
        )

    async def land(self) -> None:
        await self._command("land", lambda now: self.logic.command_land(now, self._est_or_zero()))

    async def _command(self, what: str, act: Callable[[float], MavResult]) -> None:
        """One command and its COMMAND_ACK after :attr:`command_latency_s`; the faults."""
        if self.on_command is not None:
            self.on_command(what)
        await asyncio.sleep(self.command_latency_s)
        if what in self.silent or self.link_down:
            self.commands.append((self.now, what, "no answer"))
            timeout_s = self.command_timeout_s
            if timeout_s is None:
                await asyncio.Event().wait()  # never answered: only a cancel ends this
                raise AssertionError("unreachable")
            await asyncio.sleep(timeout_s)
            raise Px4Error(f"{what}: no answer from PX4 within {timeout_s:.0f} s")
        if what in self.refuse:
            result = self.refuse[what]
        elif what in self.ignore:
            result = MavResult.ACCEPTED
        else:
            result = act(self.now)
        self.commands.append((self.now, what, result.name))
        if result is not MavResult.ACCEPTED:
            raise Px4Error(f"{what}: {result.name}")

    def sent_commands(self) -> list[str]:
        """The commands the app sent, in order."""
        return [what for _, what, _ in self.commands]


def connect(fake: FakePx4) -> Connect:
    """``connect`` for ``FlightApp``: yields ``fake`` (started), stops it on the way out."""

    @contextlib.asynccontextmanager
    async def open_fake(stop: asyncio.Event) -> AsyncIterator[Autopilot]:
        fake.start()
        try:
            yield fake
        finally:
            await fake.stop()

    return open_fake


def unreachable(
    url: str = "udpin://127.0.0.1:14541", timeout_s: float = 1.0, attempts: int = 2
) -> Connect:
    """No autopilot answers: ``attempts`` tries of ``timeout_s`` (loop time), one warning
    each, then :class:`Px4Error`; :class:`ConnectStoppedError` as soon as the stop event is
    set (the messages of ``Px4.connect``)."""

    @contextlib.asynccontextmanager
    async def open_nothing(stop: asyncio.Event) -> AsyncIterator[Autopilot]:
        for attempt in range(1, attempts + 1):
            await unless_stopped(
                stop,
                asyncio.sleep(timeout_s),
                ConnectStoppedError("stopped while connecting to PX4"),
            )
            log.warning("no autopilot on %s after %.0f s (try %d/%d)", url, timeout_s,
                        attempt, attempts)  # fmt: skip
        raise Px4Error(f"no PX4 heartbeat on {url} after {attempts} × {timeout_s:.0f} s")
        yield  # pragma: no cover (never reached: makes this an async generator)

    return open_nothing


def connect_until_stopped() -> Connect:
    """PX4 never appears and the app waits for it without a deadline, until stopped."""

    @contextlib.asynccontextmanager
    async def open_never(stop: asyncio.Event) -> AsyncIterator[Autopilot]:
        await stop.wait()
        raise ConnectStoppedError("stopped while connecting to PX4")
        yield  # pragma: no cover

    return open_never


def _conforms(fake: FakePx4) -> Autopilot:
    return fake  # mypy checks here that FakePx4 satisfies the Autopilot protocol
