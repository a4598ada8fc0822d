"""A stand-in for a flight controller running PX4 in HITL (``SYS_HITL`` 1) on its USB serial
port, for the conformance suite of the world's HITL link (``mock-px4 --hil-serial``).

It holds the master end of a pseudo-terminal pair (``os.openpty()``); the world opens the
slave end as it would open ``/dev/ttyACM0``. Written from what PX4 does on that port, not
from this project's code:

* **Silent until a HEARTBEAT.** PX4's ``cdcacm_autostart`` scans the bytes arriving on the
  USB port and starts MAVLink there only once it finds a HEARTBEAT frame: MAVLink 1
  ``FE 09 seq sys comp 00`` or MAVLink 2 ``FD 09 incompat compat seq sys comp 00 00 00``.
  The stand-in scans the raw bytes the same way and sends nothing before.
* **Then MAVLink, in real time.** Its own HEARTBEAT (autopilot 12 = PX4, quadrotor, at
  1 Hz), a STATUSTEXT (as PX4 sends its start-up messages), and HIL_ACTUATOR_CONTROLS from
  its stream at a wall-clock 200 Hz, whatever the simulator does: ``time_usec`` the board's
  own clock, ``mode`` with HIL_ENABLED (32) and SAFETY_ARMED (128) when armed, ``flags``
  the motor bitmask 0x0F (in HITL it is not the lockstep flag). No lockstep.
* **Samples stamped on arrival.** PX4's receiver in HITL stamps every HIL_SENSOR with its own
  clock when it arrives and ignores ``time_usec``; the stand-in records each arrival time
  (``time.monotonic``) with the sample, decoded as strictly as PX4 decodes it
  (:class:`tests.px4_sitl_standin.SensorDecoder`: every bit of a group, ranges, MAVLink 2),
  so the test can compare the sample count with the wall time.
* **No ground truth.** In HITL a HIL_STATE_QUATERNION would override EKF2 (state-level HIL):
  each one is counted as an error.

Everything else it receives is recorded by type (the router's COMMAND_LONG from UDP, say).
Faults: stop the actuator stream (a stalled firmware), send raw bytes, close the port.
"""

from __future__ import annotations

import collections
import os
import select
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mav

from tests.px4_sitl_standin import Sensor, SensorDecoder

MAV_AUTOPILOT_PX4 = 12
MODE_CUSTOM = 1
MODE_STABILIZE = 16
MODE_HIL = 32  # MAV_MODE_FLAG_HIL_ENABLED: PX4 sets it in HITL
MODE_ARMED = 128
MOTOR_MASK = 0x0F  # HIL_ACTUATOR_CONTROLS.flags in HITL: bit i set for a motor output i
CONTROLS_HZ = 200.0  # PX4 configures the HIL_ACTUATOR_CONTROLS stream at 200 Hz
STATUS_TEXT = b"standin: HITL ready"


def find_heartbeat(buf: bytes | bytearray) -> bool:
    """Whether ``buf`` holds the start of a HEARTBEAT frame, as ``cdcacm_autostart`` looks for
    it: ``FE 09 . . . 00`` (MAVLink 1: msgid at byte 5) or ``FD 09 . . . . . 00 00 00``
    (MAVLink 2: the 3-byte msgid at bytes 7-9)."""
    for i in range(len(buf)):
        if buf[i] == 0xFE and i + 6 <= len(buf) and buf[i + 1] == 9 and buf[i + 5] == 0:
            return True
        if (
            buf[i] == 0xFD
            and i + 10 <= len(buf)
            and buf[i + 1] == 9
            and buf[i + 7 : i + 10] == b"\x00\x00\x00"
        ):
            return True
    return False


@dataclass
class HitlRecord:
    """What the stand-in saw and sent (lists appended by its thread)."""

    gate_open_at: float | None = None  # monotonic time the HEARTBEAT was found
    bytes_before_gate: int = 0
    heartbeats: list[tuple[float, Any]] = field(default_factory=list)  # after the gate
    samples: list[tuple[float, Sensor]] = field(default_factory=list)  # (arrival, sample)
    truth: int = 0  # HIL_STATE_QUATERNION: an error in HITL
    others: collections.Counter[str] = field(default_factory=collections.Counter)
    messages: list[Any] = field(default_factory=list)  # every other message, in order
    controls_sent: int = 0
    bytes_in: int = 0  # world -> board, after the gate too
    bytes_out: int = 0  # board -> world
    write_blocked: int = 0  # frames the full pty refused (the world not reading)


class Px4HitlStandin:
    """PX4 in HITL on the master end ``fd`` of a pty (see the module docstring). ``armed``
    and ``controls``: what its stream says; ``answer_after_s``: how long after the first
    HEARTBEAT it starts (PX4 needs some time to start MAVLink)."""

    def __init__(
        self,
        fd: int,
        sysid: int = 1,
        *,
        armed: bool = False,
        controls: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0),
        answer_after_s: float = 0.0,
        answer: bool = True,
    ) -> None:
        os.set_blocking(fd, False)
        self.fd = fd
        self.armed = armed
        self.controls = controls
        self.answer_after_s = answer_after_s
        self.answer = answer
        self.streaming = True  # HIL_ACTUATOR_CONTROLS on
        self.heartbeats_sent = 0
        self.mav = mav.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.parser = mav.MAVLink(None)
        self.parser.robust_parsing = True
        self.decoder = SensorDecoder()
        self.record = HitlRecord()
        self.rejections = self.decoder.rejections
        self._scan = bytearray()
        self._stop = threading.Event()
        self._outbox: collections.deque[bytes] = collections.deque()
        self._lock = threading.Lock()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="px4-hitl-standin", daemon=True)

    # -- control from the test -------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._thread.join(timeout_s)
        assert not self._thread.is_alive(), "the stand-in's thread did not stop"

    def send(self, frame: bytes) -> None:
        """Raw bytes to the world, from the stand-in's thread (a malformed frame, say)."""
        with self._lock:
            self._outbox.append(frame)

    def send_msg(self, msg: Any) -> None:
        self.send(bytes(msg.pack(self.mav)))

    @property
    def board_usec(self) -> int:
        return int((time.monotonic() - self._t0) * 1e6) + 1

    def wait(self, predicate: Any, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not predicate():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            time.sleep(0.01)

    # -- the thread ------------------------------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / CONTROLS_HZ
        next_controls = next_beat = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self._open():
                if now >= next_beat:
                    self._heartbeat()
                    next_beat = now + 1.0
                if self.streaming and now >= next_controls:
                    self._controls()
                    next_controls = max(next_controls + period, now - period)
                with self._lock:
                    while self._outbox:
                        self._write(self._outbox.popleft())
                wait = max(0.0, min(next_controls, next_beat) - time.monotonic())
            else:
                wait = 0.05
            ready, _, _ = select.select([self.fd], [], [], min(wait, 0.05))
            if ready:
                self._read()

    def _open(self) -> bool:
        """The gate is open (a HEARTBEAT was seen) and the start-up delay has passed."""
        rec = self.record
        return (
            self.answer
            and rec.gate_open_at is not None
            and time.monotonic() >= rec.gate_open_at + self.answer_after_s
        )

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 65536)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # EIO: no one holds the slave end
            time.sleep(0.01)
            return
        rec = self.record
        if rec.gate_open_at is None:
            rec.bytes_before_gate += len(data)
            self._scan += data
            if find_heartbeat(self._scan):
                rec.gate_open_at = time.monotonic()
                data = bytes(self._scan)  # the HEARTBEAT itself is read as MAVLink too
            else:
                del self._scan[:-16]  # a frame's header may straddle two reads
                return
        rec.bytes_in += len(data)
        stamp = time.monotonic()
        for msg in self.parser.parse_buffer(data) or []:
            self._take(msg, stamp)

    def _take(self, msg: Any, stamp: float) -> None:
        rec = self.record
        if not self.decoder.framing(msg):
            return
        kind = msg.get_type()
        if kind == "HIL_SENSOR":
            s = self.decoder.sensor(msg)
            if s is not None:
                rec.samples.append((stamp, s))
        elif kind == "HIL_STATE_QUATERNION":
            rec.truth += 1
        elif kind == "HEARTBEAT":
            rec.heartbeats.append((stamp, msg))
        else:
            rec.others[kind] += 1
            rec.messages.append(msg)

    def _heartbeat(self) -> None:
        first = self.heartbeats_sent == 0
        base = MODE_CUSTOM | MODE_HIL | (MODE_ARMED if self.armed else 0)
        self._write(bytes(self.mav.heartbeat_encode(2, MAV_AUTOPILOT_PX4, base, 0, 3)
                          .pack(self.mav)))  # fmt: skip
        self.heartbeats_sent += 1
        if first:
            text = STATUS_TEXT.ljust(50, b"\x00")
            self._write(bytes(self.mav.statustext_encode(6, text).pack(self.mav)))

    def _controls(self) -> None:
        values = [float(c) for c in self.controls] + [0.0] * 12
        mode = MODE_CUSTOM | MODE_STABILIZE | MODE_HIL | (MODE_ARMED if self.armed else 0)
        msg = self.mav.hil_actuator_controls_encode(self.board_usec, values, mode, MOTOR_MASK)
        self._write(bytes(msg.pack(self.mav)))
        self.record.controls_sent += 1

    def _write(self, frame: bytes) -> None:
        try:
            n = os.write(self.fd, frame)
        except (BlockingIOError, OSError):
            self.record.write_blocked += 1
            return
        self.record.bytes_out += n
