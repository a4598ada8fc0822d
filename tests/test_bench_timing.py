"""The benchmarks' shared helpers (``bench/timing.py``): what they report is what was measured."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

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
