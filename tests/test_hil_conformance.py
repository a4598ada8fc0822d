"""Conformance of the world's SITL server (``mock-px4 --hil-sitl``) to PX4's simulator
MAVLink API, checked by a stand-in written from PX4's documented behaviour
(``tests/px4_sitl_standin.py``), not from this project's firmware.

One flight (a module fixture) of one vehicle in a calm copy of p1 (no disturbances), driven
by the stand-in as PX4 SITL would drive it: connect, boot without answering (the world
free-runs), then lockstep. Phases, in ticks of 4 ms after boot:

* rest: disarmed, every control 0 (as PX4 sends them);
* gate: disarmed but with every control at 0.9 (not what PX4 sends: the world's arming
  gate must keep the motors off);
* hover: armed, the stand-in's own altitude and attitude loop (on its gyro and the ground
  truth, mixed with PX4's quad-X geometry) climbs to 1 m and holds; one reply is dropped
  (the world waits --hil-wait, says so, goes on) and one held back (the world must wait);
* pulses: from hover, each motor alone gets +0.15 for 100 ms, open loop, then the loop
  takes over again.

The checks read what the stand-in recorded. Separate processes check the truth stream
only when asked, the bounded wait when PX4 stops answering, two vehicles (one clock, a
second connection refused, one vehicle's PX4 going away), actuator frames the world must
refuse, the end of ``--duration`` and PX4 never connecting. Lines on stderr are counted by
when they appear (the world's stderr is line-buffered), not by their wording: one line
while the fault is there, whatever its words.

Expectations that are PX4's, from its simulator module: time is PX4's clock (strictly
increasing, positive, 4000 µs at 250 Hz); every bit of each group; specific force in FRD
(level at rest ≈ (0, 0, −g)); gauss; hPa; MAVLink 2. Motor numbering is PX4's quad-X:
motor 1 front-right and 2 back-left spin counter-clockwise seen from above, 3 front-left
and 4 back-right clockwise. A rotor at (x, y) in FRD pushing up (−z) gives the body the
torque (−y·f, x·f, 0), and a counter-clockwise rotor's drag turns the body clockwise seen
from above, positive about the down axis: so motor 1 alone gives roll rate < 0, pitch > 0,
yaw > 0; motor 2 roll > 0, pitch < 0, yaw > 0; motor 3 roll > 0, pitch > 0, yaw < 0; motor 4
roll < 0, pitch < 0, yaw < 0.
"""

from __future__ import annotations

import contextlib
import math
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightapp.config import load_vehicle
from flightapp.model.airframe import QuadX
from mock_px4.sensors import EARTH_FIELD_NED_GAUSS, HOME_ALT_AMSL_M
from tests.px4_sitl_standin import (
    GROUPS,
    STEP_US,
    Px4SitlStandin,
    Record,
    Sensor,
    Truth,
    WorldClosed,
)
from tests.support import free_tcp_port

pytestmark = pytest.mark.slow  # real processes, partly in real time: not in make check

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "deploy" / "vehicles" / "exp_0p722kg.yaml"
HOST = "127.0.0.1"
FULL_MASK = GROUPS["accel"] | GROUPS["gyro"] | GROUPS["mag"] | GROUPS["baro"]  # 0x1BFF
HOME_LAT, HOME_LON = 47.397742, 8.545594
# Below PX4's 1 s receive timeout, as a simulator's wait must be, and far above what a
# loaded CI machine takes to schedule the stand-in (at 0.3 s a clean-clone run beside
# the rest of the suite tripped it six times in one flight).
HIL_WAIT_S = 0.8
BOOT = 50
REST, GATE, HOVER = 125, 125, 1000
PULSE, RECOVER, DELTA = 25, 250, 0.15
DROP_AT, HOLD_AT, HOLD_S = BOOT + REST + GATE + 650, BOOT + REST + GATE + 750, 0.1
WAIT_S = 30.0  # bound on any one wait of a test (process start included)

# Motor positions in FRD (in arm lengths / √2) and spin (+1: counter-clockwise from above).
MOTOR_XY = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]])
MOTOR_CCW = np.array([1.0, 1.0, -1.0, -1.0])
# Signs of (roll, pitch, yaw) rate, FRD, of each motor alone (derived in the docstring).
PULSE_SIGNS = {1: (-1, 1, 1), 2: (1, -1, 1), 3: (1, 1, -1), 4: (-1, -1, -1)}


# -- the world process -------------------------------------------------------------------


def calm_scenario(tmp: Path) -> Path:
    """p1 without its seeded disturbances (their torque is as large as a yaw pulse's)."""
    src = ROOT / "deploy" / "scenarios" / "p1.yaml"
    spec = yaml.safe_load(src.read_text(encoding="utf-8"))
    spec.pop("disturbances", None)
    spec.pop("faults", None)
    for key in ("graph", "vehicle"):
        spec[key] = str((src.parent / spec[key]).resolve())
    path = tmp / "calm.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    return path


def free_ports(n: int) -> int:
    """The first of ``n`` consecutive free loopback TCP ports."""
    for _ in range(50):
        base = free_tcp_port()
        with contextlib.ExitStack() as stack:
            try:
                for k in range(1, n):
                    s = stack.enter_context(socket.socket())
                    s.bind((HOST, base + k))
            except OSError:
                continue
        return base
    raise RuntimeError("no consecutive free ports")


@dataclass
class World:
    proc: subprocess.Popen[bytes]
    port: int
    stderr_path: Path

    def stderr(self) -> list[str]:
        return self.stderr_path.read_text(encoding="utf-8").splitlines()

    def stderr_beyond(self, n: int, timeout_s: float = 5.0) -> list[str]:
        """The lines after the first ``n``, once there is at least one (or ``timeout_s``
        has passed: the world's stderr is line-buffered, so a line it wrote before what
        the stand-in has since read is there)."""
        deadline = time.monotonic() + timeout_s
        while len(lines := self.stderr()) <= n and time.monotonic() < deadline:
            time.sleep(0.01)
        return lines[n:]

    def stop(self) -> int:
        """SIGTERM (the world closes its connections and exits 0), bounded, then kill."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(10.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10.0)
            raise AssertionError("the world did not exit within 10 s of SIGTERM") from None


@contextlib.contextmanager
def world(tmp: Path, ids: str = "1", *extra: str, duration: float = 120.0) -> Iterator[World]:
    n = len(range(int(ids.split("-")[0]), int(ids.split("-")[-1]) + 1))
    port = free_ports(n)
    err = tmp / f"world-{port}.stderr"
    cmd = [
        sys.executable,
        "-m",
        "mock_px4.cli",
        "--ids",
        ids,
        "--hil-sitl",
        "--hil-host",
        HOST,
        "--hil-port",
        str(port),
        "--scenario",
        str(calm_scenario(tmp)),
        "--vehicle",
        str(VEHICLE),
        "--duration",
        str(duration),
        "--hil-speed",
        "0",  # lockstep as fast as the stand-in answers (its checks are on simulated time)
        *extra,
    ]
    with err.open("w", encoding="utf-8") as f:
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=f)
    w = World(proc, port, err)
    try:
        yield w
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(10.0)


# -- the stand-in's own flight loop --------------------------------------------------------


def euler(q: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """Roll, pitch, yaw (ZYX) of a body FRD -> NED quaternion."""
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def rotation(q: tuple[float, float, float, float]) -> np.ndarray:
    """The matrix of a body -> NED quaternion (w, x, y, z)."""
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


class HoverLoop:
    """Altitude, velocity and attitude loop of the stand-in's own, on its gyro and the
    ground truth, mixed with PX4's quad-X geometry into motors 1..4."""

    def __init__(self, vehicle: Path, height_m: float = 1.0) -> None:
        p = load_vehicle(vehicle)
        self.mass, self.g = p.mass_kg, p.gravity_m_s2
        self.inertia = np.array(p.inertia_kg_m2)
        self.rotor_max = p.thrust_max_n / 4.0
        self.curve = p.thrust_curve
        a = p.arm_length_m / math.sqrt(2.0)
        xy = a * MOTOR_XY
        mix = np.vstack([np.ones(4), -xy[:, 1], xy[:, 0], p.yaw_moment_per_thrust_m * MOTOR_CCW])
        self.unmix = np.linalg.inv(mix)
        self.height = height_m
        self.alt0: float | None = None
        self.yaw0 = 0.0
        self.integral = 0.0

    def command(self, s: Sensor, t: Truth) -> list[float]:
        roll, pitch, yaw = euler(t.q)
        if self.alt0 is None:
            self.alt0, self.yaw0 = t.alt_m, yaw
        vn, ve, vd = t.vel_ned_m_s
        err = self.height - (t.alt_m - self.alt0)
        self.integral = max(-0.5, min(0.5, self.integral + err * STEP_US * 1e-6))
        az = max(-3.0, min(3.0, 6.0 * err + 4.0 * vd + 1.0 * self.integral))  # vd: down
        an, ae = -1.0 * vn, -1.0 * ve  # hold still horizontally
        fwd = math.cos(yaw) * an + math.sin(yaw) * ae
        right = -math.sin(yaw) * an + math.cos(yaw) * ae
        roll_sp = max(-0.2, min(0.2, right / self.g))
        pitch_sp = max(-0.2, min(0.2, -fwd / self.g))
        thrust = self.mass * (self.g + az) / max(math.cos(roll) * math.cos(pitch), 0.7)
        dyaw = math.remainder(self.yaw0 - yaw, math.tau)
        angle_err = np.array([roll_sp - roll, pitch_sp - pitch, dyaw])
        rate = np.array(s.gyro if s.gyro is not None else (0.0, 0.0, 0.0))
        kp, kd = np.array([150.0, 150.0, 30.0]), np.array([20.0, 20.0, 10.0])
        torque = self.inertia * (kp * angle_err - kd * rate)
        rotor = self.unmix @ np.array([thrust, *torque])
        share = np.clip(rotor / self.rotor_max, 0.0, 1.0)
        k = self.curve
        u = share if k == 0.0 else (-(1 - k) + np.sqrt((1 - k) ** 2 + 4 * k * share)) / (2 * k)
        return [float(v) for v in u]


@dataclass
class Flight:
    record: Record
    stderr: list[str]
    said_at_drop: list[str]  # the lines the world wrote while the dropped reply was due
    said_after_drop: list[str]  # every line from the drop to the end of the flight
    exit_status: int
    commands: dict[int, list[float]]  # tick index -> motors 1..4 sent (armed)
    pulses: dict[int, int]  # motor -> first tick of its pulse
    phases: dict[str, range]
    predicted_hover: float
    wall_s: float


def fly(tmp: Path) -> Flight:
    commands: dict[int, list[float]] = {}
    pulses: dict[int, int] = {}
    p = load_vehicle(VEHICLE)
    predicted = QuadX.of(p).hover_command(p)
    a0 = BOOT
    phases = {
        "rest": range(a0, a0 + REST),
        "gate": range(a0 + REST, a0 + REST + GATE),
        "hover": range(a0 + REST + GATE, a0 + REST + GATE + HOVER),
    }
    end = a0 + REST + GATE + HOVER + 4 * (PULSE + RECOVER)
    standin = Px4SitlStandin(1, boot_ticks=BOOT, drop={DROP_AT}, delay_s={HOLD_AT: HOLD_S})
    loop = HoverLoop(VEHICLE)
    start = time.monotonic()
    with world(tmp, "1", "--hil-wait", str(HIL_WAIT_S)) as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            s = standin.boot(WAIT_S)
            truth: Truth | None = None
            hold: list[float] | None = None
            n_before = 0
            said_at_drop: list[str] = []
            while True:
                i = len(standin.record.ticks) - 1
                if i == DROP_AT:
                    n_before = len(w.stderr())
                if i == DROP_AT + 1:  # the world went on: what did it say meanwhile?
                    said_at_drop = w.stderr_beyond(n_before)
                if standin.record.truth:
                    truth = standin.record.truth[-1]
                if i in phases["rest"]:
                    standin.answer([0.0] * 4, armed=False)
                elif i in phases["gate"]:
                    standin.controls_when_disarmed = True
                    standin.answer([0.9] * 4, armed=False)
                    standin.controls_when_disarmed = False
                else:
                    assert truth is not None, "no ground truth after asking for it"
                    u = loop.command(s, truth)
                    j = i - phases["hover"].stop
                    if j >= 0:
                        motor, offset = divmod(j, PULSE + RECOVER)
                        if offset == 0:
                            pulses[motor + 1] = i
                            hold = commands[i - 1]
                        if offset < PULSE:
                            assert hold is not None
                            u = list(hold)
                            u[motor] = min(u[motor] + DELTA, 1.0)
                    commands[i] = u
                    standin.answer(u, armed=True)
                if i + 1 >= end:
                    break
                s = standin.next_tick(WAIT_S)
            wall = time.monotonic() - start
            said_after_drop = w.stderr()[n_before:]
            status = w.stop()  # PX4 still connected: a shutdown, not a lost link
        finally:
            standin.close()
        return Flight(
            standin.record,
            w.stderr(),
            said_at_drop,
            said_after_drop,
            status,
            commands,
            pulses,
            phases,
            predicted,
            wall,
        )


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return fly(tmp_path_factory.mktemp("hil-flight"))


def truth_at(rec: Record) -> dict[int, Truth]:
    """Ground truth by the index of the tick it followed."""
    return {t.after_tick: t for t in rec.truth}


def mean(vectors: list[tuple[float, float, float] | None]) -> np.ndarray:
    assert vectors and all(v is not None for v in vectors)
    out: np.ndarray = np.mean(np.array(vectors, dtype=float), axis=0)
    return out


# -- clock and framing ------------------------------------------------------------------


def test_time_is_positive_strictly_increasing_in_steps_of_4000_us(flight: Flight) -> None:
    times = np.array([s.time_usec for s in flight.record.ticks])
    assert times[0] == STEP_US  # the spec's first value, and positive
    assert np.all(np.diff(times) == STEP_US), np.unique(np.diff(times))
    rej = flight.record.rejections
    assert not (rej["time_not_increasing"] or rej["time_not_positive"] or rej["time_step"])


def test_every_frame_is_mavlink2_and_every_group_complete(flight: Flight) -> None:
    rec = flight.record
    assert not rec.rejections, rec.rejections  # no partial group, id, range, framing, CRC
    assert {s.fields_updated for s in rec.ticks} == {FULL_MASK}
    assert all(s.id == 0 for s in rec.ticks) and not rec.other_sensors
    assert "HIL_GPS" not in rec.others  # indoors: none unless a scenario asks


def test_lockstep_one_reply_per_tick_and_the_world_waits(flight: Flight) -> None:
    rec = flight.record
    assert rec.boot_ticks == BOOT
    answered = [r.tick for r in rec.replies]
    expected = [i for i in range(BOOT, len(rec.ticks)) if i != DROP_AT]
    assert answered == expected
    assert all(r.time_usec == rec.ticks[r.tick].time_usec and r.flags == 1 for r in rec.replies)
    assert rec.stepped_without_reply == 0  # the held reply was waited for
    assert rec.poll_timeouts == 0  # PX4 would have logged "poll timeout"


def test_a_dropped_reply_is_waited_for_said_once_and_the_world_goes_on(flight: Flight) -> None:
    rec = flight.record
    assert rec.ticks[DROP_AT + 1].time_usec == rec.ticks[DROP_AT].time_usec + STEP_US
    said = flight.said_at_drop
    assert len(said) == 1 and "vehicle 1" in said[0], flight.stderr  # one line, naming it
    # and no more about it than, at most, one line when it answers again
    assert len(flight.said_after_drop) <= 2, flight.said_after_drop
    assert not any("Traceback" in ln for ln in flight.stderr)


def test_sigterm_exits_0(flight: Flight) -> None:
    assert flight.exit_status == 0, flight.stderr


def test_world_heartbeats(flight: Flight) -> None:
    hbs = flight.record.heartbeats
    for hb in hbs:
        assert (hb.type, hb.autopilot) == (0, 8)
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 51)
    if flight.wall_s > 2.5:  # 1 Hz of wall time: at least one in that time
        assert hbs


# -- ground truth ------------------------------------------------------------------------


def test_truth_follows_its_tick_at_the_interval_asked(flight: Flight) -> None:
    rec = flight.record
    assert rec.truth
    for t in rec.truth:
        assert t.after_tick >= 0 and t.time_usec == rec.ticks[t.after_tick].time_usec
    times = np.array([t.time_usec for t in rec.truth])
    gaps = np.diff(times)
    assert set(gaps.tolist()) <= {STEP_US, 2 * STEP_US}, np.unique(gaps)  # never late
    span = times[-1] - times[0]
    assert abs((len(times) - 1) - span / 5000) <= 1.0, (len(times), span)  # 200 Hz on average
    acks = [a for a in rec.acks if a.command == 511]
    assert acks and acks[0].result == 0  # MAV_RESULT_ACCEPTED


def test_truth_units_at_rest(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    rest = [at[i] for i in flight.phases["rest"] if i in at]
    assert rest
    for t in rest:
        assert abs(t.lat_deg - HOME_LAT) < 1e-5 and abs(t.lon_deg - HOME_LON) < 1e-5
        assert abs(t.alt_m - HOME_ALT_AMSL_M) < 0.05  # mm on the wire
        assert np.allclose(t.vel_ned_m_s, 0.0, atol=0.011)  # cm/s on the wire
        roll, pitch, _ = euler(t.q)
        assert abs(roll) < 1e-3 and abs(pitch) < 1e-3
    # mm/s²: at rest a kinematic acceleration reads ~0, a specific force ~9810 mm/s²;
    # either way not the m/s² or mG slip (a factor 1000 or 1.02)
    for t in rest:
        assert (
            abs(np.linalg.norm(t.accel_m_s2)) < 0.5 or abs(np.linalg.norm(t.accel_m_s2) - 9.8) < 0.5
        )


# -- sensors: units and physics ----------------------------------------------------------


def test_at_rest_level_the_accelerometer_reads_minus_g_and_the_gyro_zero(flight: Flight) -> None:
    g = load_vehicle(VEHICLE).gravity_m_s2
    rest = [flight.record.ticks[i] for i in flight.phases["rest"]]
    acc = mean([s.accel for s in rest])
    assert np.allclose(acc, (0.0, 0.0, -g), atol=0.2), acc  # FRD specific force, m/s²
    assert abs(acc[2] + 9.81) < 0.2
    assert np.allclose(mean([s.gyro for s in rest]), 0.0, atol=0.01)


def test_the_magnetometer_reads_the_configured_field(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    field_ned = np.array(EARTH_FIELD_NED_GAUSS)
    pairs = [(rec.ticks[i], at[i]) for i in flight.phases["rest"] if i in at]
    ned = np.mean([rotation(t.q) @ np.array(s.mag) for s, t in pairs], axis=0)
    assert np.allclose(ned, field_ned, atol=0.003), ned  # gauss, body FRD -> NED by the truth
    body = mean([s.mag for s, _ in pairs])
    assert abs(np.linalg.norm(body) - np.linalg.norm(field_ned)) < 0.003
    incl = math.degrees(math.atan2(body[2], math.hypot(body[0], body[1])))  # level at rest
    expected = math.degrees(math.atan2(field_ned[2], math.hypot(field_ned[0], field_ned[1])))
    assert abs(incl - expected) < 0.5 and 60.0 < expected < 66.0


def isa_altitude(pressure_pa: float) -> float:
    """ISA below 11 km: T = 288.15 − 0.0065 h, p = 101325 (T / 288.15)^5.256."""
    return float((288.15 / 0.0065) * (1.0 - (pressure_pa / 101325.0) ** (1.0 / 5.256)))


def test_the_barometer_agrees_with_the_truth_and_isa(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    pairs = [(s, at[i]) for i, s in enumerate(rec.ticks) if i in at]
    assert len(pairs) > 500
    for s, t in pairs:
        assert s.pressure_pa is not None and s.pressure_alt_m is not None
        assert s.temperature_c is not None
        assert abs(isa_altitude(s.pressure_pa) - t.alt_m) < 0.6  # 1 Pa of noise ≈ 8 cm
        assert abs(s.pressure_alt_m - t.alt_m) < 0.6
        assert abs(s.temperature_c - (15.0 - 0.0065 * t.alt_m)) < 2.0  # °C
    hover = [(s, at[i]) for i, s in enumerate(rec.ticks) if i in at and i in flight.phases["hover"]]
    climbed = max(t.alt_m for _, t in hover) - HOME_ALT_AMSL_M
    assert climbed > 0.5  # the check above covered a change of height


def test_the_accelerometer_is_the_specific_force_of_the_truth(flight: Flight) -> None:
    """f = Rᵀ(a − g): over 100 ms windows of the flight, a from the truth's velocity."""
    rec = flight.record
    at = truth_at(rec)
    g = load_vehicle(VEHICLE).gravity_m_s2
    tilts = []
    first = flight.phases["hover"].start + 200
    for start in range(first, len(rec.ticks) - 30, 25):
        i0 = next((i for i in range(start, start + 5) if i in at), None)
        i1 = next((i for i in range(start + 25, start + 30) if i in at), None)
        if i0 is None or i1 is None:
            continue
        dt = (rec.ticks[i1].time_usec - rec.ticks[i0].time_usec) * 1e-6
        a_ned = (np.array(at[i1].vel_ned_m_s) - np.array(at[i0].vel_ned_m_s)) / dt
        window = [at[i] for i in range(i0, i1) if i in at]
        r_mean = np.mean([rotation(t.q) for t in window], axis=0)
        expected = r_mean.T @ (a_ned - np.array([0.0, 0.0, g]))
        measured = mean([rec.ticks[i].accel for i in range(i0 + 1, i1 + 1)])
        assert np.allclose(measured, expected, atol=0.35), (i0, measured, expected)
        tilts.append(max(abs(v) for v in euler(at[i0].q)[:2]))
    assert max(tilts) > 0.03  # some windows were tilted enough to tell frames apart


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def test_the_gyro_integrates_to_the_truth_attitude(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    for motor, i0 in flight.pulses.items():
        i0 = next(i for i in range(i0 - 3, i0 + 3) if i in at)
        i1 = next(i for i in range(i0 + 75, i0 + 80) if i in at)
        q = np.array(at[i0].q)
        for i in range(i0, i1):
            w = 0.5 * (np.array(rec.ticks[i].gyro) + np.array(rec.ticks[i + 1].gyro))
            dt = (rec.ticks[i + 1].time_usec - rec.ticks[i].time_usec) * 1e-6
            angle = float(np.linalg.norm(w)) * dt
            axis = w / np.linalg.norm(w) if angle > 0 else w
            dq = np.array([math.cos(angle / 2), *(math.sin(angle / 2) * axis)])
            q = quat_mul(q, dq)  # body rates: q̇ = ½ q ⊗ (0, ω)
        truth_q = np.array(at[i1].q)
        err = 2 * math.acos(min(1.0, abs(float(q @ truth_q))))
        turned = 2 * math.acos(min(1.0, abs(float(np.array(at[i0].q) @ truth_q))))
        assert turned > 0.03, (motor, turned)
        assert err < 0.1 * turned + 0.005, (motor, err, turned)


# -- closed loop -------------------------------------------------------------------------


def test_disarmed_the_vehicle_does_not_move_whatever_the_controls(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    gate = [at[i] for i in flight.phases["gate"] if i in at]
    first = gate[0]
    for t in gate:
        assert abs(t.alt_m - first.alt_m) <= 0.001
        assert abs(t.lat_deg - first.lat_deg) < 1e-7 and abs(t.lon_deg - first.lon_deg) < 1e-7
        assert np.allclose(t.q, first.q, atol=1e-4)
    acc = mean([rec.ticks[i].accel for i in flight.phases["gate"]])
    rest = mean([rec.ticks[i].accel for i in flight.phases["rest"]])
    assert np.allclose(acc, rest, atol=0.05)
    assert all(r.mode == 1 for r in rec.replies if r.tick in flight.phases["gate"])


def test_hover_is_reached_at_the_predicted_command(flight: Flight) -> None:
    rec = flight.record
    at = truth_at(rec)
    window = range(flight.phases["hover"].stop - 250, flight.phases["hover"].stop)
    heights = [at[i].alt_m - HOME_ALT_AMSL_M for i in window if i in at]
    assert abs(np.mean(heights) - 1.0) < 0.1 and np.ptp(heights) < 0.1, heights
    assert all(abs(at[i].vel_ned_m_s[2]) < 0.1 for i in window if i in at)
    collective = np.mean([np.mean(flight.commands[i]) for i in window])
    assert abs(collective - flight.predicted_hover) < 0.05 * flight.predicted_hover, (
        collective,
        flight.predicted_hover,
    )


@pytest.mark.parametrize("motor", [1, 2, 3, 4])
def test_one_motor_alone_gives_the_rates_of_px4s_quad_x(flight: Flight, motor: int) -> None:
    rec = flight.record
    at = truth_at(rec)
    i0 = flight.pulses[motor]
    before = [i for i in range(i0 - 5, i0) if i in at]
    end = [i for i in range(i0 + PULSE - 5, i0 + PULSE) if i in at]
    d_truth = np.mean([at[i].rates for i in end], axis=0) - np.mean(
        [at[i].rates for i in before], axis=0
    )
    d_gyro = mean([rec.ticks[i].gyro for i in range(i0 + PULSE - 5, i0 + PULSE)]) - mean(
        [rec.ticks[i].gyro for i in range(i0 - 5, i0)]
    )
    signs = PULSE_SIGNS[motor]
    for axis, sign in enumerate(signs):
        name = ("roll", "pitch", "yaw")[axis]
        assert sign * d_truth[axis] > 0.02, (motor, name, "truth", d_truth)
        assert sign * d_gyro[axis] > 0.02, (motor, name, "gyro", d_gyro)


# -- separate processes -------------------------------------------------------------------


def test_truth_is_sent_only_once_asked_and_at_that_interval(tmp_path: Path) -> None:
    standin = Px4SitlStandin(1, boot_ticks=10, state_interval_us=None)
    with world(tmp_path) as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            standin.boot(WAIT_S)
            for k in range(200):
                if k == 100:
                    standin.request_state(20000)
                standin.answer([0.0] * 4, armed=False)
                standin.next_tick(WAIT_S)
        finally:
            standin.close()
    rec = standin.record
    asked_at = 10 + 100  # the tick answered right after the request
    assert all(t.after_tick >= asked_at for t in rec.truth), "truth sent before it was asked"
    times = np.array([t.time_usec for t in rec.truth])
    gaps = np.diff(times).tolist()
    assert len(times) >= 5 and set(gaps[1:]) == {20000}, gaps  # a multiple of the step: exact
    # the first may come at the first step after the request, ahead of the grid by < a step
    assert 20000 - STEP_US <= gaps[0] <= 20000, gaps


def test_a_silent_px4_gets_a_bounded_wait_said_once_and_time_goes_on(tmp_path: Path) -> None:
    standin = Px4SitlStandin(1, boot_ticks=10)
    with world(tmp_path, "1", "--hil-wait", "0.2") as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            standin.boot(WAIT_S)
            standin.fly(25, [0.0] * 4, armed=False, timeout_s=WAIT_S)
            n_before = len(w.stderr())
            standin.stop_answering()
            for _ in range(8):
                standin.next_tick(WAIT_S)
            said = w.stderr_beyond(n_before)
            status = w.stop()
        finally:
            standin.close()
        lines = w.stderr()
    times = [s.time_usec for s in standin.record.ticks]
    assert np.all(np.diff(times) == STEP_US)
    assert standin.record.poll_timeouts == 0  # the wait stayed below PX4's 1 s
    assert len(said) == 1 and "vehicle 1" in said[0], lines  # once, not once per step
    assert status == 0 and not any("Traceback" in ln for ln in lines)


def test_two_vehicles_each_on_its_port_in_one_lockstep(tmp_path: Path) -> None:
    a, b = Px4SitlStandin(1, boot_ticks=10), Px4SitlStandin(2, boot_ticks=10)
    with world(tmp_path, "1-2") as w:
        try:
            a.connect(HOST, w.port, WAIT_S)
            b.connect(HOST, w.port + 1, WAIT_S)
            try:  # PX4 never has two: refused, or closed at once
                with socket.create_connection((HOST, w.port), 5.0) as extra:
                    extra.settimeout(5.0)
                    with contextlib.suppress(ConnectionResetError):
                        assert extra.recv(1024) == b""
            except ConnectionRefusedError:
                pass
            a.boot(WAIT_S)
            b.boot(WAIT_S)
            for k in range(100):
                a.answer([0.0] * 4, armed=False)
                b.answer([0.0] * 4, armed=False)
                if k == 99:
                    n_before = len(w.stderr())
                    b.close()  # vehicle 2's PX4 goes away, owing nothing: vehicle 1 goes on
                    break
                a.next_tick(WAIT_S)
                b.next_tick(WAIT_S)
            for _ in range(20):
                a.next_tick(WAIT_S)
                a.answer([0.0] * 4, armed=False)
            said = w.stderr_beyond(n_before)
            status = w.stop()
        finally:
            a.close()
            b.close()
        lines = w.stderr()
    for st in (a, b):
        assert not st.record.rejections
        assert st.record.stepped_without_reply == 0
    ta = [s.time_usec for s in a.record.ticks]
    tb = [s.time_usec for s in b.record.ticks]
    assert tb == ta[: len(tb)] and np.all(np.diff(ta) == STEP_US)  # one clock for both
    assert sum(f"tcp://{HOST}:{w.port + k}" in ln for k in (0, 1) for ln in lines) >= 2
    assert len(said) == 1 and "vehicle 2" in said[0], lines  # the EOF of vehicle 2, one line
    assert status == 0 and not any("Traceback" in ln for ln in lines)


def test_the_world_ends_after_its_duration_with_exit_0(tmp_path: Path) -> None:
    standin = Px4SitlStandin(1, boot_ticks=10)
    with world(tmp_path, "1", duration=0.5) as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            standin.boot(WAIT_S)
            with pytest.raises((WorldClosed, ConnectionError)):
                for _ in range(1000):
                    standin.answer([0.0] * 4, armed=False)
                    standin.next_tick(WAIT_S)
        finally:
            standin.close()
        status = w.proc.wait(WAIT_S)
    assert status == 0
    assert standin.record.ticks[-1].time_usec <= 500_000 + STEP_US
    assert standin.record.ticks[-1].time_usec >= 500_000 - STEP_US


@pytest.mark.parametrize("ids", ["1", "1-2"])
def test_px4_never_connecting_exits_2_in_one_line(tmp_path: Path, ids: str) -> None:
    standin = Px4SitlStandin(1)
    with world(tmp_path, ids, "--hil-connect-timeout", "2") as w:
        if ids == "1-2":
            standin.connect(HOST, w.port, WAIT_S)  # vehicle 1 connects, vehicle 2 never
        try:
            status = w.proc.wait(WAIT_S)
        finally:
            standin.close()
        lines = w.stderr()
    missing = 2 if ids == "1-2" else 1
    errors = [ln for ln in lines if ln.startswith("mock-px4: error:")]
    assert status == 2 and len(errors) == 1, lines
    assert f"vehicle {missing}" in errors[0] and "did not connect" in errors[0]
    assert f"tcp://{HOST}:{w.port + missing - 1}" in errors[0]
    assert not any("Traceback" in ln for ln in lines)
    assert all(ln.startswith("mock-px4:") for ln in lines), lines


def test_bad_actuator_frames_are_never_acted_on(tmp_path: Path) -> None:
    """Armed, motors at 0 on the floor; then for 20 ticks only frames the world must refuse,
    each asking 0.9 on every motor (which would lift the vehicle within a few ticks): one
    out of [0, 1], one NaN, one stamped with the previous tick's time, one with a bad CRC.
    The world must take none: it waits its bounded wait and goes on with the motors off."""
    standin = Px4SitlStandin(1, boot_ticks=10)
    mav = standin.mav

    def frame(t: int, controls: list[float]) -> bytes:
        out: bytes = mav.hil_actuator_controls_encode(t, controls + [0.0] * 12, 129, 1).pack(mav)
        return out

    with world(tmp_path, "1", "--hil-wait", "0.05") as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            standin.boot(WAIT_S)
            standin.fly(30, [0.0] * 4, armed=True, timeout_s=WAIT_S)
            standin.stop_answering()
            for k in range(20):
                t = standin.record.ticks[-1].time_usec
                bad = [
                    frame(t, [1.5, 0.9, 0.9, 0.9]),
                    frame(t, [float("nan"), 0.9, 0.9, 0.9]),
                    frame(t - STEP_US, [0.9] * 4),
                    bytes(frame(t, [0.9] * 4)[:-1]) + bytes([frame(t, [0.9] * 4)[-1] ^ 0xFF]),
                ][k % 4]
                standin.send_frame(bad)
                standin.next_tick(WAIT_S)
            standin.silent = False
            for _ in range(50):
                standin.answer([0.0] * 4, armed=True)
                standin.next_tick(WAIT_S)
            status = w.stop()
        finally:
            standin.close()
        lines = w.stderr()
    rec = standin.record
    assert not rec.rejections and np.all(np.diff([s.time_usec for s in rec.ticks]) == STEP_US)
    on_floor = [t.alt_m for t in rec.truth if t.after_tick >= 10 + 20]
    assert on_floor and max(on_floor) - min(on_floor) <= 0.001, max(on_floor) - min(on_floor)
    assert status == 0 and not any("Traceback" in ln for ln in lines), lines
