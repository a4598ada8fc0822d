"""The kind of CPU a result was computed on, as far as its last bits go.

numpy picks its SIMD kernels by the CPU it runs on, and kernels of other widths round a sum or
a transcendental function otherwise in the last bit. A flight is chaotic enough to carry such
a bit to a visible difference: the same lockstep rehearsal repeats to the bit on one kind of
CPU and differs by about half a millimetre of formation RMS across kinds
(``docs/performance.md``). Results that are compared bit for bit, or reused as if flown
again, say which kind computed them.
"""

from __future__ import annotations

import platform
from pathlib import Path


def cpu_kind() -> str:
    """``x86-64``, ``x86-64-avx512`` (other SIMD kernels, other last bits) or, off x86, the
    machine's name (``aarch64``); ``unknown`` where it cannot be told."""
    machine = platform.machine()
    if machine not in ("x86_64", "AMD64"):
        return machine or "unknown"
    try:
        flags = Path("/proc/cpuinfo").read_text(encoding="utf-8")
    except OSError:
        return "unknown"
    return "x86-64-avx512" if "avx512f" in flags else "x86-64"


__all__ = ["cpu_kind"]
