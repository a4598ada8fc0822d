"""The world for a board in HITL (``mock-px4 --hil-serial``): bytes per second on the serial
link, against 921 600 baud (not a test).

    .venv/bin/python bench/bench_hitl.py [--seconds 5]

The world runs as its own process on the slave end of a pseudo-terminal pair; the PX4 HITL
stand-in of the tests (``tests/px4_hitl_standin.py``) holds the master end in this process
and answers as a board does: silent until a HEARTBEAT, then its own HEARTBEAT at 1 Hz and
HIL_ACTUATOR_CONTROLS at 200 Hz of wall time. After the first second of samples, the bytes
each way are counted over ``--seconds`` of wall time:

- ``world_to_board``: HIL_SENSOR at 250 Hz and the world's HEARTBEAT at 1 Hz;
- ``board_to_world``: HIL_ACTUATOR_CONTROLS at 200 Hz and the board's HEARTBEAT at 1 Hz;

each in bytes/s and as a fraction of the line: 921 600 baud with 8N1 is 10 bits a byte,
92 160 bytes/s (USB CDC has no baud; it is what a real UART at that rate carries). Also the
frame sizes on the wire, the rates seen, and the spacing of the samples as the board stamps
them on arrival (p50, p99, max, ms). Prints JSON with the machine's speed probe before and
after.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
import numpy as np  # noqa: E402
from speed import probe  # noqa: E402

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mock_px4.hil import HilSensor  # noqa: E402
from mock_px4.hil_link import HilEncoder  # noqa: E402
from tests.px4_hitl_standin import MOTOR_MASK, Px4HitlStandin  # noqa: E402

LINE_BYTES_S = 921_600 / 10  # 8N1: start + 8 data + stop bits per byte


def frame_sizes() -> dict[str, int]:
    """The frames' lengths on the wire, MAVLink 2 (trailing zero bytes of a payload cut)."""
    enc = HilEncoder(1)
    rest = ((0.01, -0.02, -9.81), (0.001, 0.002, -0.003), (0.21, 0.01, 0.43))
    sample = HilSensor(4000, *rest, 955.0, 488.0, 15.0)
    board = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    mode = 1 | 16 | 32 | 128  # custom, stabilize, HIL, armed
    controls = board.hil_actuator_controls_encode(10**9, [0.5] * 4 + [0.0] * 12, mode, MOTOR_MASK)
    return {
        "hil_sensor": len(enc.sensor(sample)),
        "world_heartbeat": len(enc.heartbeat()),
        "hil_actuator_controls": len(controls.pack(board)),
        "board_heartbeat": len(board.heartbeat_encode(2, 12, 161, 0, 3).pack(board)),
    }


def measure(seconds: float) -> dict[str, object]:
    master, slave = os.openpty()
    tty.setraw(slave)
    board = Px4HitlStandin(master, armed=False)
    board.start()
    cmd = [sys.executable, "-m", "mock_px4.cli", "--id", "1", "--hil-serial",
           f"{os.ttyname(slave)}:921600", "--hil-route-gcs", "0", "--hil-route-sdk", "0",
           "--duration", str(seconds + 10)]  # fmt: skip
    world = subprocess.Popen(cmd, cwd=ROOT, stderr=subprocess.DEVNULL)
    rec = board.record
    try:
        board.wait(lambda: len(rec.samples) >= 250, 60, "a second of samples")
        t0, in0, out0 = time.monotonic(), rec.bytes_in, rec.bytes_out
        n0, c0 = len(rec.samples), rec.controls_sent
        time.sleep(seconds)
        t1, in1, out1 = time.monotonic(), rec.bytes_in, rec.bytes_out
        n1, c1 = len(rec.samples), rec.controls_sent
    finally:
        world.terminate()
        world.wait(30)
        board.stop()
        os.close(slave)
        os.close(master)
    span = t1 - t0
    stamps = np.array([a for a, _ in rec.samples[n0:n1]])
    gaps_ms = np.diff(stamps) * 1e3
    w2b, b2w = (in1 - in0) / span, (out1 - out0) / span
    return {
        "seconds": round(span, 3),
        "world_to_board": {
            "bytes_s": round(w2b),
            "of_921600_baud": round(w2b / LINE_BYTES_S, 3),
            "hil_sensor_hz": round((n1 - n0) / span, 1),
        },
        "board_to_world": {
            "bytes_s": round(b2w),
            "of_921600_baud": round(b2w / LINE_BYTES_S, 3),
            "hil_actuator_controls_hz": round((c1 - c0) / span, 1),
        },
        "line_bytes_s": LINE_BYTES_S,
        "sample_spacing_ms": {
            "p50": round(float(np.percentile(gaps_ms, 50)), 3),
            "p99": round(float(np.percentile(gaps_ms, 99)), 3),
            "max": round(float(gaps_ms.max()), 3),
        },
        "standin_write_blocked": rec.write_blocked,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=5.0)
    a = p.parse_args()
    before = probe()
    result = measure(a.seconds)
    after = probe()
    sizes = frame_sizes()
    expected = {
        "world_to_board_bytes_s": 250 * sizes["hil_sensor"] + sizes["world_heartbeat"],
        "board_to_world_bytes_s": 200 * sizes["hil_actuator_controls"] + sizes["board_heartbeat"],
    }
    out = {"probe_before": before, "probe_after": after, "frame_bytes": sizes}
    out |= {"expected_from_sizes": expected, "measured": result}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
