"""``flightapp --loop-cpu N``: the event loop's thread on CPU N, every other thread off it.

The pinning itself runs in a child process (pinning the test runner's threads would pin the
rest of the suite); the app's use of it runs in-process on simulated time with the pinning
recorded instead of done.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from flightapp.app.affinity import LoopPin, cpu_list
from flightapp.app.cli import main as app_main
from tests.support import assert_usage_error, run_main
from tests.test_app_lifecycle import config, fake, fly, start

ROOT = Path(__file__).resolve().parents[1]
ALLOWED = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
needs_two_cpus = pytest.mark.skipif(len(ALLOWED) < 2, reason="needs two CPUs to pin apart")

CHILD = textwrap.dedent(
    """
    import json, os, sys, threading
    from flightapp.app.affinity import LoopPin

    cpu = int(sys.argv[1])
    gate = threading.Event()
    workers = [threading.Thread(target=gate.wait, daemon=True) for _ in range(3)]
    for w in workers:
        w.start()
    pin = LoopPin(cpu)
    moved = pin.apply()
    masks = {int(t): os.sched_getaffinity(int(t)) for t in os.listdir("/proc/self/task")}
    late = threading.Thread(target=gate.wait, daemon=True)  # started by the pinned loop
    late.start()
    late_before = sorted(os.sched_getaffinity(late.native_id))
    moved_again = pin.apply()
    print(json.dumps({
        "me": threading.get_native_id(),
        "moved": moved,
        "moved_again": moved_again,
        "masks": {str(t): sorted(m) for t, m in masks.items()},
        "late_before": late_before,
        "late_after": sorted(os.sched_getaffinity(late.native_id)),
        "others": sorted(pin.others),
    }))
    gate.set()
    """
)


def test_cpu_sets_are_written_as_the_kernel_writes_them() -> None:
    assert cpu_list([3, 0, 1, 2, 6]) == "0-3,6"
    assert cpu_list([5]) == "5"
    assert cpu_list([0, 2, 4]) == "0,2,4"
    assert cpu_list([]) == ""


def test_a_cpu_the_process_may_not_use_or_its_only_one_is_refused() -> None:
    with pytest.raises(ValueError, match=r"CPU 7 is not one this process may run on \(0-3\)"):
        LoopPin(7, allowed={0, 1, 2, 3})
    with pytest.raises(ValueError, match=r"only one .* need another"):
        LoopPin(2, allowed={2})
    pin = LoopPin(1, allowed={0, 1, 3})
    assert (pin.cpu, pin.others) == (1, frozenset({0, 3}))


@needs_two_cpus
@pytest.mark.slow  # a real process
def test_the_loop_gets_its_cpu_and_every_other_thread_the_rest() -> None:
    cpu = ALLOWED[-1]
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(cpu)],
        capture_output=True, text=True, timeout=60, cwd=ROOT, check=True,
    )  # fmt: skip
    seen = json.loads(out.stdout)
    others = [c for c in ALLOWED if c != cpu]
    assert seen["others"] == others
    masks = seen["masks"]
    assert masks.pop(str(seen["me"])) == [cpu]
    assert len(masks) >= 3 and seen["moved"] == len(masks)  # the three workers at least
    assert all(m == others for m in masks.values()), masks
    # A thread the loop starts afterwards inherits the loop's CPU until the next apply.
    assert seen["late_before"] == [cpu]
    assert seen["late_after"] == others
    assert seen["moved_again"] == seen["moved"] + 1


@pytest.mark.parametrize(
    ("value", "words"),
    [
        ("4000", "argument --loop-cpu: CPU 4000 is not one this process may run on"),
        ("4096", "argument --loop-cpu: must be 0..4095"),
        ("-1", "argument --loop-cpu:"),
        ("one", "argument --loop-cpu:"),
    ],
)
def test_a_bad_loop_cpu_is_one_line(tmp_path: Path, value: str, words: str) -> None:
    graph = ROOT / "deploy" / "graphs" / "p1.yaml"
    argv = ["--id", 1, "--graph", graph, "--log-dir", tmp_path, "--loop-cpu", value]
    proc = run_main(app_main, *argv)
    assert_usage_error(proc, "flightapp", words)


def test_the_app_pins_its_loop_once_connected_and_again_in_formation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Pinned after PX4 and Zenoh have started their threads (before the barrier), and again
    when the formation starts; the flight log says where the loop ran."""
    applied: list[int] = []

    def record(pin: LoopPin) -> int:  # what apply would do, not done: this is the test runner
        applied.append(pin.cpu)
        return 4

    monkeypatch.setattr(LoopPin, "apply", record)
    cfg = dataclasses.replace(config(tmp_path), loop_cpu=LoopPin(1, allowed={0, 1, 5}))
    out = fly(cfg, fake(cfg), start)
    assert out.code == 0
    assert applied == [1, 1]
    pinned = [{k: v for k, v in r.items() if k != "t"} for r in out.log.topics["/affinity"]]
    assert pinned == [
        {"loop_cpu": 1, "other_cpus": [0, 5], "threads_moved": 4, "phase": phase}
        for phase in ("connect", "formation")
    ]
