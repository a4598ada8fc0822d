"""The world (N vehicles, one batched RK4 per tick) and the airframe seam between firmware
and world: PX4's quad-X motor numbering, the mixer, the thrust curve, a weak motor."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from flightapp.config import load_scenario, load_vehicle
from flightapp.model import frames
from flightapp.model.airframe import QuadX
from flightapp.model.dynamics import VehicleParams
from mock_px4.autopilot import Guidance, GuidanceKind
from mock_px4.vehicle import InnerLoops, MockVehicle, MockVehicleConfig, attitude_law
from mock_px4.world import World

ROOT = Path(__file__).resolve().parents[1]
PARAMS = load_vehicle(ROOT / "deploy/vehicles/exp_0p722kg.yaml")

# PX4's quad-X (docs: airframe reference "Quadrotor x"): motor -> (roll, pitch, yaw) rate
# signs in FRD. 1 front-right and 2 rear-left spin counter-clockwise, 3 and 4 clockwise.
QUAD_X_SIGNS = {1: (-1, 1, 1), 2: (1, -1, 1), 3: (1, 1, -1), 4: (-1, -1, -1)}


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_each_motor_alone_turns_the_body_as_px4_numbers_it(motor: int) -> None:
    world = World(PARAMS, 1, motor_time_constant_s=0.0)
    world.x[0, 2] = 5.0
    world.commands[0, motor - 1] = 0.5
    for _ in range(5):
        world.step()
    rates_frd = frames.flu_to_frd(world.x[0, 9:12])
    assert tuple(np.sign(rates_frd).astype(int)) == QUAD_X_SIGNS[motor]


@pytest.mark.parametrize("curve", [0.0, 0.3])
def test_hover_at_the_motor_command_the_vehicle_file_predicts(curve: float) -> None:
    """Every motor at the predicted hover command (weight over maximum thrust, through the
    thrust curve) holds a level vehicle still; 2 % above, it climbs."""
    params = dataclasses.replace(PARAMS, thrust_curve=curve)
    airframe = QuadX.of(params)
    u = airframe.hover_command(params)
    share = params.hover_thrust_n / params.thrust_max_n
    assert (1 - curve) * u + curve * u * u == pytest.approx(share, rel=1e-12)
    world = World(params, 2, motor_time_constant_s=0.02)
    world.x[:, 2] = 2.0
    world.rotor_thrust_n[:] = params.hover_thrust_n / 4
    world.commands[0] = u
    world.commands[1] = 1.02 * u
    for _ in range(500):
        world.step()
    assert np.abs(world.x[0, 3:6]).max() < 1e-9 and world.x[0, 2] == pytest.approx(2.0, abs=1e-9)
    assert world.x[1, 5] > 0.1


def test_firmware_hovers_near_the_predicted_command() -> None:
    config = MockVehicleConfig()
    law = attitude_law(load_scenario(ROOT / "deploy/scenarios/p1.yaml"), "pid")
    v = MockVehicle(PARAMS, law, config)
    v.x[0, 2] = 1.5
    target = np.array([0.0, 0.0, 1.5])
    commands = []
    for _ in range(5 * config.physics_hz):
        v.step(Guidance(GuidanceKind.HOLD, target_pos=target), v.pos, v.vel)
        commands.append(v.world.commands[0].copy())
    mean = np.array(commands[-config.physics_hz :]).mean()
    assert mean == pytest.approx(QuadX.of(PARAMS).hover_command(PARAMS), rel=0.01)


def test_the_mixer_gives_the_wrench_back_and_yaw_gives_way_first() -> None:
    airframe = QuadX.of(PARAMS)
    thrust, torque = np.array([8.0, 8.0]), np.array([[0.05, -0.03, 0.02], [0.3, -0.1, 0.1]])
    rotor = airframe.thrust_of(airframe.commands(thrust, torque))
    back_thrust, back_torque = airframe.wrench(rotor)
    np.testing.assert_allclose(back_thrust[0], 8.0)
    np.testing.assert_allclose(back_torque[0], torque[0], atol=1e-12)
    # Row 2 asks for more yaw than the rotors can give beside its roll and pitch: roll,
    # pitch and thrust stay, yaw is cut to what fits.
    assert 0.0 < back_torque[1, 2] < 0.1
    np.testing.assert_allclose(back_torque[1, :2], torque[1, :2], atol=1e-12)
    assert back_thrust[1] == pytest.approx(8.0)


def test_a_weak_motor_loses_lift_and_turns_the_body() -> None:
    """Motor 1 (front-right, counter-clockwise) at 40 %: lift drops by 0.6 of its share,
    the right side drops (τx > 0 in FLU), the nose drops (τy > 0), the body yaws left."""
    airframe = QuadX.of(PARAMS)
    world = World(PARAMS, 1, motor_time_constant_s=0.0)
    world.x[0, 2] = 5.0
    world.commands[:] = airframe.commands(np.array([8.0]), np.zeros((1, 3)))
    world.motor_efficiency[0] = [0.4, 1.0, 1.0, 1.0]
    world.step()
    assert world.thrust_n[0] == pytest.approx(8.0 - 0.6 * 2.0)
    a = PARAMS.arm_length_m / np.sqrt(2)
    k = PARAMS.yaw_moment_per_thrust_m
    np.testing.assert_allclose(world.torque_n_m[0], [1.2 * a, 1.2 * a, 1.2 * k], atol=1e-12)


def test_a_world_of_n_is_n_worlds_of_one() -> None:
    """Rows never mix: five vehicles under their own commands, disturbances, mass changes
    and weak motors, one of them on the floor, fly in one world as in five."""
    n, ticks = 5, 600
    rng = np.random.default_rng(7)
    big = World(PARAMS, n)
    small = [World(PARAMS, 1) for _ in range(n)]
    big.x[:, 0:3] = rng.uniform(-1, 1, (n, 3))
    big.x[:, 2] = [1.0, 2.0, 0.0, 1.5, 3.0]  # vehicle 3 starts on the floor
    big.x[:, 6:9] = rng.uniform(-0.1, 0.1, (n, 3))
    for i, w in enumerate(small):
        w.x[:] = big.x[i]
    big.motor_efficiency[1] = [1.0, 0.5, 1.0, 1.0]
    small[1].motor_efficiency[0] = [1.0, 0.5, 1.0, 1.0]
    for _ in range(ticks):
        commands = np.clip(0.39 + 0.05 * rng.standard_normal((n, 4)), 0, 1)
        commands[2] = 0.1  # too little to lift off
        force, torque = rng.normal(0, 0.3, (n, 3)), rng.normal(0, 0.01, (n, 3))
        mass = rng.uniform(0, 0.05, n)
        big.commands[:], big.force_dist_n[:], big.torque_dist_n_m[:] = commands, force, torque
        big.mass_delta_kg[:] = mass
        big.step()
        for i, w in enumerate(small):
            w.commands[:], w.force_dist_n[:], w.torque_dist_n_m[:] = (
                commands[i],
                force[i],
                torque[i],
            )
            w.mass_delta_kg[:] = mass[i]
            w.step()
    together = np.vstack([w.x for w in small])
    np.testing.assert_allclose(big.x, together, rtol=0.0, atol=1e-12)
    assert big.x[2, 2] == 0.0 and big.x[[0, 3, 4], 2].min() > 0.0  # one held down, three up
    assert np.ptp(big.x[:, 2]) > 0.1  # they did fly apart: the comparison compared something


def test_a_world_needs_a_vehicle_and_a_lag_that_is_not_negative() -> None:
    with pytest.raises(ValueError, match="at least one vehicle"):
        World(VehicleParams(), 0)
    with pytest.raises(ValueError, match="motor_time_constant_s"):
        World(VehicleParams(), 1, motor_time_constant_s=-0.1)


def _fly_firmware(
    vehicles: list[MockVehicle], step: Callable[[], None], ticks: int, off_until_s: float
) -> None:
    """Three vehicles: one with its motors off until ``off_until_s`` (its law restarts
    then), one holding a position, one on attitude setpoints. ``step()`` ticks the world."""
    hold = Guidance(GuidanceKind.HOLD, target_pos=np.array([1.0, 0.5, 1.2]))
    for k in range(ticks):
        t = k / 500
        rho = np.array([0.1 * np.sin(3 * t), 0.05, 0.2 * t])
        guidance = [
            Guidance(GuidanceKind.MOTORS_OFF) if t < off_until_s else hold,
            hold,
            Guidance(GuidanceKind.ATTITUDE, attitude_rho=rho, thrust_frac=0.36),
        ]
        for v, g in zip(vehicles, guidance, strict=True):
            v.command(g, v.pos, v.vel)
        step()


def _world_of(n: int) -> tuple[InnerLoops, list[MockVehicle]]:
    scenario = load_scenario(ROOT / "deploy/scenarios/p1.yaml")
    config = MockVehicleConfig()
    inner = InnerLoops(attitude_law(scenario, "fntsmc", n), config.world(PARAMS, n), config)
    vehicles = [MockVehicle(PARAMS, inner, config, index=i) for i in range(n)]
    for i, v in enumerate(vehicles):
        v.x[0, 0:3] = [float(i), 0.0, 1.0]
    return inner, vehicles


def _tick(inner: InnerLoops) -> Callable[[], None]:
    def step() -> None:
        inner.run()
        inner.world.step()

    return step


def test_firmware_of_a_world_of_n_flies_as_n_alone() -> None:
    """The batched inner loops compute each vehicle's law on its own row: in one world
    the three fly as each flies alone (to 1e-12 over 0.4 s: numpy's vector sin/cos may
    round the last bit by array length, and the sliding mode's switching grows such a
    bit by orders of magnitude per second)."""
    inner, together = _world_of(3)
    scenario = load_scenario(ROOT / "deploy/scenarios/p1.yaml")
    config = MockVehicleConfig()
    alone = [MockVehicle(PARAMS, attitude_law(scenario, "fntsmc"), config) for _ in range(3)]
    for v, w in zip(alone, together, strict=True):
        v.x[:] = w.x
    _fly_firmware(together, _tick(inner), 200, off_until_s=0.2)

    def step_each() -> None:
        for v in alone:
            v.inner.run()
            v.world.step()

    _fly_firmware(alone, step_each, 200, off_until_s=0.2)
    np.testing.assert_allclose(inner.world.x, np.vstack([v.x for v in alone]), rtol=0, atol=1e-12)
    assert together[0].pos[2] > 0.0 and np.ptp(inner.world.x[:, 2]) > 0.05


def test_one_vehicles_firmware_never_moves_anothers_bits() -> None:
    """Two worlds of three, alike but for vehicle 1's motors (off for 0.2 s in one, for
    1 s in the other): vehicles 2 and 3 fly the same to the last bit for 2 s."""
    first, one = _world_of(3)
    second, other = _world_of(3)
    _fly_firmware(one, _tick(first), 1000, off_until_s=0.2)
    _fly_firmware(other, _tick(second), 1000, off_until_s=1.0)
    np.testing.assert_array_equal(first.world.x[1:], second.world.x[1:])
    assert np.abs(first.world.x[0] - second.world.x[0]).max() > 0.01  # vehicle 1 differs


class _Recorder:
    """A datagram transport that keeps what it was asked to send."""

    def __init__(self) -> None:
        self.sent: list[tuple[bytes, tuple[str, int]]] = []

    def sendto(self, data: bytes, addr: tuple[str, int]) -> None:
        self.sent.append((data, addr))


def test_a_stream_pass_goes_out_packed_and_parses_back_message_for_message() -> None:
    from pymavlink.dialects.v20 import common as mavlink

    from mock_px4.endpoint import DATAGRAM_MAX, _Sink

    sink, recorder = _Sink(), _Recorder()
    sink.transport = recorder  # type: ignore[assignment]
    sink.peers = {("127.0.0.1", 1), ("127.0.0.1", 2)}
    tx = mavlink.MAVLink(sink, srcSystem=3, srcComponent=1)
    N = 200  # of 21 bytes each: four datagrams, between the two sent alone
    tx.system_time_send(1, 0)  # outside a pass: a datagram of its own
    with sink.packed():
        for k in range(N):  # more than one datagram holds
            tx.system_time_send(k + 10**12, k)
    tx.system_time_send(2, 0)
    for peer in sink.peers:
        datagrams = [data for data, addr in recorder.sent if addr == peer]
        assert len(datagrams) == 6 and max(map(len, datagrams)) <= DATAGRAM_MAX
        rx = mavlink.MAVLink(None)
        got = [m.time_unix_usec for d in datagrams for m in rx.parse_buffer(d) or []]
        assert got == [1, *range(10**12, 10**12 + N), 2]


def test_the_environment_disturbs_each_row_with_its_own_surroundings() -> None:
    """A fan, a weight and a mass change on the middle vehicle of three: its row gets them
    on top of its sines, at its own position; the others get their sines alone."""
    from flightapp.model.disturbances import Fan, FanField, SuspendedMass
    from flightapp.sim.disturbance import Disturbance
    from mock_px4.environment import Environment, Surroundings

    spec = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml").spec.disturbances
    world = World(load_vehicle(ROOT / "deploy" / "vehicles" / "sim_0p8kg.yaml"), 3)
    world.x[:, 0:3] = [[0.0, 0.0, 1.5], [1.0, 0.0, 1.5], [5.0, 5.0, 1.5]]
    fan = FanField((Fan((0.0, 0.0, 1.5), (1.0, 0.0), 0.8, 0.5, 3.0),), turbulence=0.0)
    weight = SuspendedMass(0.1, 0.5)
    sines = [Disturbance.draw(spec, 1, seed) for seed in (1, 2, 3)]
    rows = [Surroundings(sines[0]), Surroundings(sines[1], fan, [weight], lambda t: -0.1 * t),
            Surroundings(sines[2])]  # fmt: skip
    t = 2.0
    Environment(rows).apply(world, t)
    for i in (0, 2):
        np.testing.assert_array_equal(world.force_dist_n[i], sines[i].force_n.position(t)[0])
        assert world.mass_delta_kg[i] == 0.0
    extra = fan.force(world.x[1, 0:3], t) + weight.force(t)
    assert extra[0] > 0.0 and extra[2] < 0.0  # the fan pushes along x, the weight pulls down
    np.testing.assert_allclose(
        world.force_dist_n[1], sines[1].force_n.position(t)[0] + extra, rtol=0, atol=1e-15
    )
    assert world.mass_delta_kg[1] == pytest.approx(-0.2)
    with pytest.raises(ValueError, match="surroundings for a world of 3"):
        Environment(rows[:2]).apply(world, t)


def test_an_endpoint_is_configured_in_its_constructor() -> None:
    from flightapp.config.schema import Fault
    from mock_px4.endpoint import MockPx4

    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    fault = Fault(kind="imu_freeze", drone=2, start_s=1.0, duration_s=0.5)
    mock = MockPx4(2, vehicle, lockstep=True, faults=[fault], internal_mocap_hz=50.0)
    assert mock.faults == [fault] and mock.firmware.internal_mocap_hz == 50.0 and mock.mocap is None
    with pytest.raises(ValueError, match=r"internal_mocap_hz must be 0\.\.1000"):
        MockPx4(2, vehicle, lockstep=True, internal_mocap_hz=-1.0)


def test_a_firmware_flies_its_vehicle_alone_on_a_fake_clock() -> None:
    """The firmware and the world's parts around it, without an endpoint: its own vision
    makes its estimate valid, it arms and takes off in AUTO; the world's sensing delivers
    HIL_SENSOR samples at the rate asked for, an ``imu_freeze`` fault repeats the last one,
    a ``thrust_loss`` weakens a motor in the world while it lasts."""
    from collections import Counter

    from flightapp.config.schema import Fault
    from mock_px4.autopilot import FlightLogic, MavResult
    from mock_px4.environment import Environment
    from mock_px4.faults import FaultSchedule
    from mock_px4.firmware import Firmware
    from mock_px4.hil import HilSensor
    from mock_px4.sensing import Sensing
    from mock_px4.sensors import Imu, ImuModel, SensorSuite

    scenario = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")
    vehicle = MockVehicle(scenario.vehicle, attitude_law(scenario, "fntsmc"), MockVehicleConfig())
    world, clock = vehicle.world, [0.0]
    freeze = Fault(kind="imu_freeze", drone=1, start_s=3.0, duration_s=0.5)
    weak = Fault(kind="thrust_loss", drone=1, start_s=3.0, duration_s=0.5, magnitude=0.2)
    faults = FaultSchedule(lambda: clock[0], [freeze, weak])
    rng = np.random.default_rng(0)
    fw = Firmware(vehicle, FlightLogic(), rng, lambda: clock[0], faults, Counter(),
                  internal_mocap_hz=50.0)  # fmt: skip
    samples: list[HilSensor] = []
    suite = SensorSuite(Imu(ImuModel(), rng, 9.8), rng.spawn(1)[0])
    sensing = Sensing(0, suite, faults, lambda: 100.0, samples.append)
    env = Environment.still(1)
    env.rows[0].faults = faults
    took_off = False
    for k in range(4 * 500):
        clock[0] = k * world.h
        if not took_off and fw.logic.can_arm(clock[0]):
            assert fw.logic.command_arm(clock[0], True) is MavResult.ACCEPTED
            assert fw.logic.command_takeoff(clock[0], fw.pos_or_zero(), 1.0) is MavResult.ACCEPTED
            took_off = True
        env.apply(world, clock[0])
        fw.before_tick(clock[0])
        vehicle.inner.run()
        world.step()
        fw.after_tick((k + 1) * world.h)
        sensing.after_tick(world, (k + 1) * world.h)
        fw.internal_vision()
        if clock[0] == pytest.approx(3.2):
            assert vehicle.motor_efficiency.tolist() == [0.8, 1.0, 1.0, 1.0]
    assert took_off and world.x[0, 2] > 0.5 and fw.estimator.valid
    stamps = np.array([s.time_usec for s in samples])
    gaps = np.diff(stamps)  # on the 2 ms physics grid: 10 ms on average
    assert len(samples) == pytest.approx(400, abs=1) and abs(gaps.mean() - 10_000) < 50
    assert gaps.min() >= 7_999 and gaps.max() <= 12_001
    frozen = [s for s in samples if 3.0 < s.t_s < 3.5]
    assert len({(s.acc_frd_m_s2, s.gyro_frd_rad_s) for s in frozen}) == 1  # repeated
    assert vehicle.motor_efficiency.tolist() == [1.0, 1.0, 1.0, 1.0]  # the loss ended


def test_the_worlds_sensing_releases_mocap_frames_after_their_latency_and_records_truth() -> None:
    from mock_px4.faults import FaultSchedule
    from mock_px4.sensing import TRUTH_HZ, Sensing
    from mock_px4.sensors import Imu, ImuModel, MocapEmulator, MocapFrame, MocapModel, SensorSuite

    world = World(PARAMS, 2)
    world.x[1, 0:3] = [1.0, 2.0, 0.5]
    rng, clock = np.random.default_rng(3), [0.0]
    mocap = MocapEmulator(MocapModel(rate_hz=100.0, latency_s=0.006, latency_jitter_s=0.0),
                          np.random.default_rng(4))  # fmt: skip
    suite = SensorSuite(Imu(ImuModel(), rng, 9.8), rng.spawn(1)[0])
    sensing = Sensing(1, suite, FaultSchedule(lambda: clock[0]), lambda: 0.0, lambda _: None, mocap)
    frames: list[MocapFrame] = []
    truth: list[tuple[list[float], float]] = []
    sensing.mocap_sink = frames.append
    sensing.truth_sink = lambda x, t: truth.append((x[0:3].tolist(), t))
    for k in range(1, 501):  # 1 s of 2 ms ticks, a wake-up every 10 ms
        clock[0] = k * world.h
        sensing.after_tick(world, clock[0])
        if k % 5 == 0:
            sensing.after_physics(world, clock[0], clock[0])
    assert len(frames) == pytest.approx(100, abs=1)  # 100 Hz, the last ones still in flight
    assert all(f.t_release_s - f.t_capture_s == pytest.approx(0.006) for f in frames)
    assert sensing.last_capture_s == frames[-1].t_capture_s
    np.testing.assert_allclose(frames[-1].position_m, [1.0, 2.0, 0.5], atol=0.01)  # row 1's
    # TRUTH_HZ in phase on the wake-ups' 10 ms grid (due at 0, first served at 10 ms)
    gaps = np.diff([t for _, t in truth])
    assert truth[0][0] == [1.0, 2.0, 0.5] and len(truth) == TRUTH_HZ + 1
    np.testing.assert_allclose(gaps[1:], 1.0 / TRUTH_HZ, atol=1e-9)
