"""Shared helper of the benchmarks: percentile summary of per-call samples."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray


def summary_us(prefix: str, samples_us: NDArray[np.float64]) -> dict[str, float]:
    """``{prefix}_us_p50``, ``_p99`` and ``_max`` of samples in microseconds."""
    return {
        f"{prefix}_us_p50": float(np.percentile(samples_us, 50)),
        f"{prefix}_us_p99": float(np.percentile(samples_us, 99)),
        f"{prefix}_us_max": float(samples_us.max()),
    }
