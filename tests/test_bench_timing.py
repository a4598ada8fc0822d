"""The benchmarks' shared helpers (``bench/timing.py``): what they report is what was measured."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from timing import as_json, summary_us


def test_a_summary_is_the_samples_percentiles() -> None:
    samples = np.arange(1.0, 101.0)
    got = summary_us("cycle", samples)
    assert got == {"cycle_us_p50": 50.5, "cycle_us_p99": 99.01, "cycle_us_max": 100.0}


def test_a_report_is_strict_json_with_null_for_what_was_not_measured() -> None:
    text = as_json({"age_ms_p99": float("nan"), "runs": [1.5, float("inf")], "n": {"x": 3}})
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"age_ms_p99": None, "runs": [1.5, None], "n": {"x": 3}}


def test_the_pair_bench_groups_threads_and_pairs_rounds() -> None:
    from bench_app_pair import b_over_a, thread_group

    assert [thread_group(n) for n in ("main", "flightapp", "rx-1", "tx-0", "acc-0", "gc")] == [
        "main", "unnamed", "zenoh", "zenoh", "zenoh", "gc"
    ]  # fmt: skip
    shares = [
        ({"main": 0.2, "process": 0.3}, {"main": 0.1, "process": 0.27}),
        ({"main": 0.1, "process": 0.2}, {"main": 0.08, "process": 0.19}),
        (None, {"main": 0.5, "process": 0.5}),  # A never flew: the round is left out
    ]
    rounds = [{"a": {"cpu_share_here": a}, "b": {"cpu_share_here": b}} for a, b in shares]
    got = b_over_a(rounds)
    assert got["main"] == pytest.approx({"median": 0.65, "min": 0.5, "max": 0.8, "rounds": 2})
    assert got["process"] == pytest.approx({"median": 0.925, "min": 0.9, "max": 0.95, "rounds": 2})


def test_thread_samples_name_the_main_thread_and_sum_by_group() -> None:
    import os
    import threading
    import time

    from bench_pi_core import ThreadSamples

    threads, pid, tid = ThreadSamples(), os.getpid(), threading.get_native_id()
    name = "main" if tid == pid else Path(f"/proc/{pid}/task/{tid}/comm").read_text().strip()
    start = time.time()
    threads.sample(pid, tid, start)
    busy_until = time.thread_time() + 0.1  # /proc counts in ticks of 10 ms
    while time.thread_time() < busy_until:  # CPU time, so a loaded machine only takes longer
        pass
    end = time.time()
    threads.sample(pid, tid, end)
    shares = threads.shares(start, end)
    assert list(shares) == [name] and shares[name] > 0.0
    assert threads.shares(start, end, lambda _: "all") == {"all": shares[name]}
    assert threads.shares(end + 1.0, end + 2.0) == {}  # no samples in that window


def test_the_benches_rehearsal_file_loads_and_flies_what_it_was_given(tmp_path: Path) -> None:
    from bench_rehearsal import rehearsal_file, star_graph

    from flightapp.rehearse.config import load_rehearsal

    graph = star_graph(2, tmp_path / "star.yaml")
    spec = rehearsal_file(tmp_path / "r.yaml", 12.5, graph, "time: realtime\nimu_hz: 100\n")
    r = load_rehearsal(spec)
    assert (r.spec.duration_s, r.spec.time, r.spec.imu_hz) == (12.5, "realtime", 100.0)
    assert r.graph_path == graph and r.formation.drone_ids == (1, 2)


def test_the_slow_core_keeps_its_gaps_in_step_with_the_machines_speed() -> None:
    from slow_core import MAX_SHARE, SpeedTracker, busy_share

    # Gaps of machine / target: what runs in them runs at the target.
    assert busy_share(100.0, 300.0) == pytest.approx(2 / 3)
    assert busy_share(60.0, 300.0) == pytest.approx(0.8)  # a faster machine gets less
    assert busy_share(100.0, 300.0, correction=1.5) == pytest.approx(0.5)
    assert busy_share(400.0, 300.0) == 0.0  # slower than the target already
    assert busy_share(1.0, 300.0) == MAX_SHARE
    tracker = SpeedTracker(seed_ns=70.0, smoothing=0.1)
    for _ in range(200):  # the machine now runs at 50 ns an iteration
        ns = tracker.add(iterations=1000, elapsed_s=50e-6)
    assert ns == pytest.approx(50.0, rel=1e-6)
    assert tracker.add(iterations=0, elapsed_s=0.0) == ns  # an empty busy phase: no news


def test_a_spread_is_min_median_max() -> None:
    from timing import spread

    assert spread([3.0, 1.0, 2.0, 5.0]) == {"min": 1.0, "median": 2.5, "max": 5.0}
    assert spread([4.0]) == {"min": 4.0, "median": 4.0, "max": 4.0}
    assert spread([]) == {}
