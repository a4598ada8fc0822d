"""Shared helpers of the benchmarks: percentile summary of per-call samples, the spread of a
few repeated figures, strict JSON."""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def summary_us(prefix: str, samples_us: NDArray[np.float64]) -> dict[str, float]:
    """``{prefix}_us_p50``, ``_p99`` and ``_max`` of samples in microseconds."""
    return {
        f"{prefix}_us_p50": float(np.percentile(samples_us, 50)),
        f"{prefix}_us_p99": float(np.percentile(samples_us, 99)),
        f"{prefix}_us_max": float(samples_us.max()),
    }


def spread(values: Sequence[float]) -> dict[str, float]:
    """``min``, ``median`` and ``max`` of a few repeated figures (rounds, seconds); empty for
    none."""
    if not values:
        return {}
    return {"min": min(values), "median": statistics.median(values), "max": max(values)}


def as_json(report: object) -> str:
    """``report`` as strict JSON (RFC 8259 has no NaN or infinity): a figure that could not
    be measured (a neighbour's age with no neighbour, say) is ``null``."""

    def finite(value: object) -> object:
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, dict):
            return {k: finite(v) for k, v in value.items()}
        if isinstance(value, list | tuple):
            return [finite(v) for v in value]
        return value

    return json.dumps(finite(report), indent=2, allow_nan=False)
