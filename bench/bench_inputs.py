"""The flight app's input path, once a period against once an input (not a test).

    .venv/bin/python bench/bench_inputs.py [--seconds 20] [--rounds 5]

Per 10 ms period the app takes two IMU samples and two mocap poses (PX4's HIGHRES_IMU and
the mocap, both at 200 Hz): ``flightapp.app.sensing.Sensing`` carries the attitude on the
gyro, the Kalman filter predicts and updates, and the flight log records the inputs. This
replays a seeded, deterministic flight's inputs (a figure at 0.5 and 1 Hz, up to 12 m/s²;
mocap 6 ± 2 ms late, 1 mm noise; the IMU's specific force from the path) the two ways, with
the same code:

- **per input**: :meth:`Sensing.fuse` after every sample and pose (a predict per sample,
  an update per pose: what the filter did before it ran once a period, to the bit) and a
  log record per input;
- **per period**: what the app does now, :meth:`Sensing.fuse` once at the period's top
  (one predict over the samples, one update from the poses) and one ``/imu`` and one
  ``/mocap`` record holding the period's inputs.

The two alternate in one process, ``--rounds`` times each, so the machine's drift hits both
alike; the figure is this thread's CPU per period (median over rounds). ``--only WAY`` replays
one way once and prints nothing, for an instruction count that no drift reaches::

    valgrind --tool=callgrind --callgrind-out-file=/dev/null \
        .venv/bin/python bench/bench_inputs.py --seconds 5 --only per_period   # (and none)

Also reported: each way's position error against the path (RMS, after the first second).
Prints JSON with the speed probe before and after.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from speed import probe
from timing import as_json

from comms.payloads import MocapPose
from flightapp.app.sensing import Sensing
from flightapp.flightlog import FlightLog
from flightapp.model import frames

PERIOD_S = 0.01
RATE_HZ = 200.0
G = 9.81

Input = tuple[float, int, Any]  # (arrival time, 0 IMU / 1 pose, its data)


def path(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Position, velocity, acceleration (ENU) and yaw of the flight at ``t`` (from rest)."""
    w = 2 * math.pi * 0.5
    c1, s1, c2, s2 = math.cos(w * t), math.sin(w * t), math.cos(2 * w * t), math.sin(2 * w * t)
    pos = np.array([0.5 * (1 - c1), 0.3 * (1 - c2), 1.0 + 0.1 * (1 - c1)])
    vel = np.array([0.5 * w * s1, 0.6 * w * s2, 0.1 * w * s1])
    acc = np.array([0.5 * w * w * c1, 1.2 * w * w * c2, 0.1 * w * w * c1])
    return pos, vel, acc, 0.3 * math.sin(0.5 * t)


def inputs(seconds: float, seed: int = 0) -> list[Input]:
    """The flight's IMU samples and poses in arrival order (the IMU 1 ms late)."""
    rng = np.random.default_rng(seed)
    out: list[Input] = []
    for k in range(1, int(seconds * RATE_HZ)):
        t = k / RATE_HZ
        _, _, acc, yaw = path(t)
        # level flight but for yaw: body ← world is Rz(−ψ); FRD flips y and z of FLU
        c, s = math.cos(yaw), math.sin(yaw)
        f_world = acc + np.array([0.0, 0.0, G])
        f_flu = (c * f_world[0] + s * f_world[1], -s * f_world[0] + c * f_world[1], f_world[2])
        yaw_rate = 0.15 * math.cos(0.5 * t)
        accel = np.array([f_flu[0], -f_flu[1], -f_flu[2]]) + rng.normal(0, 0.05, 3)
        gyro = np.array([0.0, 0.0, -yaw_rate]) + rng.normal(0, 0.002, 3)
        out.append((t + 0.001, 0, (t, tuple(accel.tolist()), tuple(gyro.tolist()))))
        t_c = t - 0.0025
        pos, _, _, yaw_c = path(t_c)
        quat = frames.matrix_to_quat_wxyz(frames.euler_to_matrix(np.array([0.0, 0.0, yaw_c])))
        pose = MocapPose(1, t_c, pos + rng.normal(0, 0.001, 3), quat)
        out.append((t_c + rng.uniform(0.004, 0.008), 1, pose))
    out.sort(key=lambda item: (item[0], item[1]))
    return out


def fly(
    events: list[Input], per_period: bool, log: FlightLog
) -> tuple[float, int, float, dict[str, int]]:
    """The inputs as the app takes them: CPU seconds, periods, position RMS (m), counters."""
    sensing = Sensing(stamps_on_clock=True)
    imu: dict[str, list[Any]] = {"stamp": [], "accel_frd": [], "gyro_frd": []}
    poses: dict[str, list[Any]] = {"t_capture": [], "t_arrival": [], "pos": [], "quat_wxyz": []}
    errors: list[float] = []
    top, i, periods = PERIOD_S, 0, 0
    cpu = time.thread_time()
    while i < len(events):
        while i < len(events) and events[i][0] < top:
            t, kind, data = events[i]
            if kind == 0:
                sensing.on_imu(data[0], data[1], data[2], t)
                if per_period:
                    imu["stamp"].append(data[0])
                    imu["accel_frd"].append(data[1])
                    imu["gyro_frd"].append(data[2])
                else:
                    sensing.fuse()
                    log.write("/imu", t, {"stamp": data[0], "accel_frd": data[1],
                                          "gyro_frd": data[2]})  # fmt: skip
            else:
                sensing.on_mocap(data, t)
                record = (data.t_capture_s, t, data.position_m.tolist(), data.quat_wxyz.tolist())
                if per_period:
                    for name, value in zip(poses, record, strict=True):
                        poses[name].append(value)
                else:
                    fused = sensing.fuse()
                    verdict = fused[-1][1].value if fused else "pending"
                    log.write("/mocap", t, dict(zip(poses, record, strict=True), verdict=verdict))
            i += 1
        if per_period:
            verdicts = {t: v.value for t, v in sensing.fuse()}
            log.write("/imu", top, imu)
            poses["verdict"] = [verdicts.get(t, "pending") for t in poses["t_capture"]]
            log.write("/mocap", top, poses)
            imu = {name: [] for name in imu}
            poses = {name: [] for name in ("t_capture", "t_arrival", "pos", "quat_wxyz")}
        state = sensing.state(top)
        periods += 1
        if state is not None and top > 1.0:
            errors.append(float(np.linalg.norm(state.pos_m - path(top)[0])))
        top += PERIOD_S
    cpu = time.thread_time() - cpu
    rms = math.sqrt(statistics.fmean(e * e for e in errors))
    return cpu, periods, rms, dict(sensing.counters)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=float, default=20.0, help="of flight replayed per round")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument(
        "--only",
        choices=("per_input", "per_period", "none"),
        help="replay one way once (or build the inputs only) and print nothing: for counting "
        "instructions, e.g. under valgrind --tool=callgrind, where the drift does not reach",
    )
    args = p.parse_args()
    events = inputs(args.seconds)
    if args.only is not None:
        if args.only != "none":
            with (
                tempfile.TemporaryDirectory() as tmp,
                FlightLog(Path(tmp) / "only.mcap", {"drone_id": "1"}) as log,
            ):
                fly(events, args.only == "per_period", log)
        return
    out: dict[str, Any] = {"speed_probe_before": probe(), "seconds": args.seconds}
    per: dict[str, list[float]] = {"per_input": [], "per_period": []}
    rms: dict[str, float] = {}
    counters: dict[str, dict[str, int]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for name in per:
                with FlightLog(Path(tmp) / f"{name}{k}.mcap", {"drone_id": "1"}) as log:
                    cpu, periods, rms[name], counters[name] = fly(events, name == "per_period", log)
                per[name].append(cpu / periods * 1e6)
    out["speed_probe_after"] = probe()
    machine = (out["speed_probe_before"]["py_loop_ns"] + out["speed_probe_after"]["py_loop_ns"]) / 2
    for name, values in per.items():
        median = statistics.median(values)
        out[name] = {
            "cpu_us_per_period_here": median,
            "cpu_us_per_period_at_reference": median / (machine / 100.0),
            "rounds_us": values,
            "position_rms_mm": rms[name] * 1e3,
            "sensing_counters": counters[name],
        }
    out["ratio_per_period_to_per_input"] = (
        out["per_period"]["cpu_us_per_period_here"] / out["per_input"]["cpu_us_per_period_here"]
    )
    print(as_json(out))


if __name__ == "__main__":
    main()
