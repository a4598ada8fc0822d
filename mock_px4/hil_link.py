"""PX4's simulator interface on the wire, as bytes (pure: no socket, no clock).

What the world and PX4 SITL exchange over their TCP stream, MAVLink 2 (``docs/mock.md``,
"PX4's simulator interface on the wire"):

- :class:`HilEncoder`: the world's frames to PX4: HIL_SENSOR (#107) of a
  :class:`~mock_px4.hil.HilSensor` sample as it is (its units are PX4's), the ground truth
  as HIL_STATE_QUATERNION (#115), a GPS fix of the true state as HIL_GPS (#113, only for a
  scenario's ``hil_gps``), the simulator's HEARTBEAT and COMMAND_ACK;
- :func:`motor_commands`: PX4's HIL_ACTUATOR_CONTROLS (#93) into the four motor commands
  of the world (PX4's quad-X order, [0, 1]), checked first; a frame that is refused says
  why (:data:`REFUSALS`) and is never acted on;
- :class:`FrameReader`: a TCP byte stream into frames: a frame may arrive split across
  reads; garbage, a bad checksum, a malformed or unknown frame is counted and skipped, and
  the scan resumes at the next frame marker, so a good frame behind garbage is still read.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from flightapp.model import frames
from mock_px4.hil import HilSensor
from mock_px4.sensors import HOME_ALT_AMSL_M

Array = NDArray[np.float64]

STEP_US = 4000  # one HIL_SENSOR per 4 ms: PX4's "Simulator IMU data provided at 250 Hz"
HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594  # PX4's default home (PX4_HOME_LAT/LON)
EARTH_RADIUS_M = 6_378_137.0  # WGS 84 equatorial radius: lat/lon of a small offset
WGS84_E2 = 6.694_379_990_14e-3  # WGS 84 first eccentricity squared
# HIL_GPS's time_usec is UNIX time (PX4 copies it to time_utc_usec): a fixed start epoch
# (2024-01-01T00:00:00Z) plus the simulated time, so runs are reproducible.
GPS_EPOCH_USEC = 1_704_067_200_000_000
GPS_FIX_3D = 3
COG_UNKNOWN = 65535  # UINT16_MAX: course over ground unknown
COG_MIN_SPEED_M_S = 0.1  # below it the course is noise: unknown
SIMULATOR_COMPONENT = 51  # jMAVSim's component id
MOTORS = 4
ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED  # 128: PX4 sends zeros without it anyway

# Why a HIL_ACTUATOR_CONTROLS is refused (counted as ``rejected_<reason>``).
REFUSALS = ("stale", "nan", "out_of_range")
# What a frame on the stream that is not one is counted as (``rejected_<reason>``).
BAD_BYTES = ("garbage", "bad_frame", "crc", "unknown_msg")

INT16 = 32767
INT32 = 2**31 - 1
UINT16 = 65535


class _Bytes:
    """The file pymavlink's ``*_send`` writes to: the last frame's bytes."""

    def __init__(self) -> None:
        self.data = b""

    def write(self, data: bytes) -> None:
        self.data = data


class HilEncoder:
    """One vehicle's simulator side of the link: its frames, sysid = the vehicle's id (PX4's
    ``MAV_SYS_ID``), component :data:`SIMULATOR_COMPONENT`, a sequence of its own."""

    def __init__(self, system_id: int) -> None:
        self._out = _Bytes()
        self.mav = mavlink.MAVLink(self._out, srcSystem=system_id, srcComponent=SIMULATOR_COMPONENT)

    def sensor(self, s: HilSensor, sensor_id: int = 0) -> bytes:
        """HIL_SENSOR of one sample: its units and FRD body frame are already PX4's."""
        self.mav.hil_sensor_send(
            s.time_usec, *s.acc_frd_m_s2, *s.gyro_frd_rad_s, *s.mag_frd_gauss,
            s.abs_pressure_hpa, 0.0, s.pressure_alt_m, s.temperature_c, s.fields_updated,
            sensor_id,
        )  # fmt: skip
        return self._out.data

    def truth(
        self, time_usec: int, x: Array, accel_enu_m_s2: Array,
        home_alt_amsl_m: float = HOME_ALT_AMSL_M,
    ) -> bytes:  # fmt: skip
        """HIL_STATE_QUATERNION of one vehicle's true state row ``x`` (12,: ENU position and
        velocity, ENU/FLU Euler angles, FLU rates) and true acceleration (ENU, m/s²)."""
        fields = truth_fields(time_usec, x, accel_enu_m_s2, home_alt_amsl_m)
        self.mav.hil_state_quaternion_send(*fields)
        return self._out.data

    def gps(
        self, time_usec: int, x: Array, eph_m: float, epv_m: float, satellites: int,
        home_alt_amsl_m: float = HOME_ALT_AMSL_M,
    ) -> bytes:  # fmt: skip
        """HIL_GPS of one vehicle's true state row ``x`` at simulated ``time_usec`` (no noise:
        the fix is the truth, in PX4's units, :func:`gps_fields`)."""
        self.mav.hil_gps_send(*gps_fields(time_usec, x, eph_m, epv_m, satellites, home_alt_amsl_m))
        return self._out.data

    def heartbeat(self) -> bytes:
        """The simulator's HEARTBEAT (jMAVSim's: generic, no autopilot, zeroed fields)."""
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return self._out.data

    def ack(self, command: int, result: int, target_system: int, target_component: int) -> bytes:
        self.mav.command_ack_send(command, result, 0, 0, target_system, target_component)
        return self._out.data


def truth_fields(
    time_usec: int, x: Array, accel_enu_m_s2: Array, home_alt_amsl_m: float = HOME_ALT_AMSL_M
) -> tuple[Any, ...]:
    """HIL_STATE_QUATERNION's fields in PX4's units: quaternion w, x, y, z of body FRD →
    NED; body rates rad/s FRD; lat/lon degE7 of PX4's default home plus the offset; alt mm
    AMSL (the barometer's home altitude plus the height);
    velocity cm/s NED; acceleration mm/s² NED (PX4 reads them ×1e-3 as m/s², not mG)."""
    east, north, up, v_e, v_n, v_u = x[0:6].tolist()
    roll, pitch, yaw, p, q, r = x[6:12].tolist()
    quat = frames.euler_to_quat_wxyz(*frames.euler_enu_flu_to_ned_frd(roll, pitch, yaw))
    lat = HOME_LAT_DEG + math.degrees(north / EARTH_RADIUS_M)
    lon = HOME_LON_DEG + math.degrees(east / (EARTH_RADIUS_M * math.cos(math.radians(lat))))
    a_e, a_n, a_u = accel_enu_m_s2.tolist()
    return (
        time_usec, quat, p, -q, -r,
        _int(lat * 1e7, INT32), _int(lon * 1e7, INT32), _int((home_alt_amsl_m + up) * 1e3, INT32),
        _int(v_n * 100, INT16), _int(v_e * 100, INT16), _int(-v_u * 100, INT16),
        0, 0,
        _int(a_n * 1e3, INT16), _int(a_e * 1e3, INT16), _int(-a_u * 1e3, INT16),
    )  # fmt: skip


def metres_per_degree(lat_deg: float) -> tuple[float, float]:
    """Metres per degree of latitude (north) and longitude (east) at ``lat_deg`` on the
    WGS 84 ellipsoid (its meridian and prime-vertical radii): a flat earth about home."""
    phi = math.radians(lat_deg)
    w = 1.0 - WGS84_E2 * math.sin(phi) ** 2
    meridian = EARTH_RADIUS_M * (1.0 - WGS84_E2) / w**1.5
    prime_vertical = EARTH_RADIUS_M / math.sqrt(w)
    return math.radians(meridian), math.radians(prime_vertical * math.cos(phi))


def gps_fields(
    time_usec: int, x: Array, eph_m: float, epv_m: float, satellites: int,
    home_alt_amsl_m: float = HOME_ALT_AMSL_M,
) -> tuple[Any, ...]:  # fmt: skip
    """HIL_GPS's fields in the units PX4's simulator module reads: ``time_usec`` UNIX µs
    (:data:`GPS_EPOCH_USEC` plus the simulated time), a 3-D fix, lat/lon degE7 of PX4's
    default home plus the ENU offset (north = y, east = x; :func:`metres_per_degree` at
    home), alt mm above sea level (the home altitude plus the height), eph/epv cm of
    accuracy (PX4 reads ×1e-2 as m; not DOP), ground speed cm/s, velocity cm/s NED, course
    over ground cdeg in [0, 35999] (:data:`COG_UNKNOWN` below 0.1 m/s), satellites, id 0."""
    east, north, up, v_e, v_n, v_u = x[0:6].tolist()
    per_lat, per_lon = metres_per_degree(HOME_LAT_DEG)
    lat = HOME_LAT_DEG + north / per_lat
    lon = HOME_LON_DEG + east / per_lon
    speed = math.hypot(v_e, v_n)
    cog = COG_UNKNOWN
    if math.isfinite(speed) and speed >= COG_MIN_SPEED_M_S:
        cog = round(math.degrees(math.atan2(v_e, v_n)) % 360.0 * 100.0) % 36000
    return (
        GPS_EPOCH_USEC + time_usec, GPS_FIX_3D,
        _int(lat * 1e7, INT32), _int(lon * 1e7, INT32), _int((home_alt_amsl_m + up) * 1e3, INT32),
        _uint(eph_m * 100, UINT16 - 1), _uint(epv_m * 100, UINT16 - 1),
        _uint(speed * 100, UINT16 - 1),
        _int(v_n * 100, INT16), _int(v_e * 100, INT16), _int(-v_u * 100, INT16),
        cog, max(0, min(255, satellites)), 0,
    )  # fmt: skip


def _uint(value: float, bound: int) -> int:
    """An unsigned field's integer, clipped to [0, ``bound``] (65535 means unknown)."""
    return max(0, min(bound, round(value))) if math.isfinite(value) else 0


def _int(value: float, bound: int) -> int:
    """A field's integer, clipped to its type (a tumbling vehicle cannot break the frame)."""
    return max(-bound, min(bound, round(value))) if math.isfinite(value) else 0


@dataclass(frozen=True)
class Motors:
    """What a HIL_ACTUATOR_CONTROLS asks of the world: the four motor commands (zeros while
    disarmed) and whether PX4 said it is armed."""

    commands: tuple[float, float, float, float]
    armed: bool


def motor_commands(msg: Any, expected_usec: int) -> Motors | str:
    """The motors of a HIL_ACTUATOR_CONTROLS that answers the HIL_SENSOR of ``expected_usec``,
    or the reason it is refused (:data:`REFUSALS`): another time (``stale``: PX4 stamps its
    answer with the time of the last HIL_SENSOR it read), a motor's control NaN (``nan``)
    or outside [0, 1] (``out_of_range``; PX4 maps a motor to [0, 1]). Disarmed (mode
    without SAFETY_ARMED): the motors get zeros, whatever the controls."""
    if msg.time_usec != expected_usec:
        return "stale"
    controls = [float(c) for c in msg.controls[:MOTORS]]
    if any(math.isnan(c) for c in controls):
        return "nan"
    if any(not 0.0 <= c <= 1.0 for c in controls):
        return "out_of_range"
    if not msg.mode & ARMED:
        return Motors((0.0, 0.0, 0.0, 0.0), False)
    return Motors((controls[0], controls[1], controls[2], controls[3]), True)


MARKER = bytes([mavlink.PROTOCOL_MARKER_V2])
HEADER_PROBE = 3  # marker, payload length, incompatibility flags
HEADER_LEN = int(mavlink.HEADER_LEN_V2)
SIGNED = int(mavlink.MAVLINK_IFLAG_SIGNED)
SIGNATURE_LEN = int(mavlink.MAVLINK_SIGNATURE_BLOCK_LEN)


def _frame_length(buf: bytearray, i: int) -> int | None:
    """The length of the frame whose marker is at ``i`` (a large number while its header is
    still on its way); None: flags this dialect cannot read (not a frame)."""
    if len(buf) - i < HEADER_PROBE:
        return HEADER_LEN + 255 + 2  # wait for the header
    flags = buf[i + 2]
    if flags & ~SIGNED:
        return None
    length = HEADER_LEN + buf[i + 1] + 2
    if flags & SIGNED:
        length += SIGNATURE_LEN
    return length


class FrameReader:
    """MAVLink 2 frames out of a byte stream fed in pieces (:meth:`feed`). What is not a
    frame is counted in :attr:`counters` under ``rejected_<reason>`` (:data:`BAD_BYTES`):
    bytes before a frame marker (``garbage``, once per run of them), a frame with unknown
    incompatibility flags (``bad_frame``), a wrong checksum (``crc``), a message id this
    dialect does not know (``unknown_msg``). An incomplete frame waits for its next bytes;
    after a bad one the scan resumes at the byte after its marker."""

    def __init__(self, counters: Counter[str] | None = None) -> None:
        self.counters: Counter[str] = counters if counters is not None else Counter()
        self._mav = mavlink.MAVLink(None)  # decode() only: stateless without signing
        self._buf = bytearray()
        self._clean = True  # False right after a bad frame: its own bytes are not garbage

    def feed(self, data: bytes) -> list[Any]:
        """The frames completed by ``data``, in order."""
        buf = self._buf
        buf += data
        out: list[Any] = []
        i = 0
        while i < len(buf):
            j = buf.find(MARKER, i)
            if (j < 0 or j > i) and self._clean:
                self.counters["rejected_garbage"] += 1
            self._clean = True
            if j < 0:
                i = len(buf)
                break
            i = j
            length = _frame_length(buf, i)
            if length is None:
                self._reject("bad_frame")
                i += 1
            elif len(buf) - i < length:
                # On its way, or a stray marker: a whole good frame behind it says which.
                later = self._next_good(buf, i)
                if later < 0:
                    break
                self._reject("bad_frame")
                i = later
            elif (reason := self._decode(buf[i : i + length], out)) is None:
                i += length
            else:
                self._reject(reason)
                i += 1
        del buf[:i]
        return out

    def _next_good(self, buf: bytearray, i: int) -> int:
        """The first marker after ``i`` that starts a whole frame with a good checksum."""
        k = buf.find(MARKER, i + 1)
        while k >= 0:
            length = _frame_length(buf, k)
            whole = length is not None and len(buf) - k >= length
            if length is not None and whole and self._decode(buf[k : k + length], []) is None:
                return k
            k = buf.find(MARKER, k + 1)
        return -1

    def _reject(self, reason: str) -> None:
        self.counters[f"rejected_{reason}"] += 1
        self._clean = False

    def _decode(self, frame: bytearray, out: list[Any]) -> str | None:
        try:
            msg = self._mav.decode(frame)
        except mavlink.MAVError as exc:
            return "crc" if "CRC" in exc.message else "bad_frame"
        except Exception:  # pymavlink raises struct.error and others on a malformed payload
            return "bad_frame"
        if isinstance(msg, mavlink.MAVLink_unknown):
            return "unknown_msg"
        out.append(msg)
        return None
