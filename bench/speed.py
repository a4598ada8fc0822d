"""How fast this machine runs Python right now, for every benchmark's JSON (not a test).

Two fixed workloads, the median of 7 runs each: ``py_loop_ns``, one iteration of a plain
Python integer loop (``s += i * i``), and ``numpy_small_op_us``, one small numpy expression
on a (1, 12) array, the size the control code works on. The *reference machine* has
``py_loop_ns`` = 100: divide a CPU time measured here by ``scale_to_reference`` to state it
there. The same machine reads 2–4× apart from one minute to the next, so a benchmark takes
the probe before and after its run and reports both.
"""

from __future__ import annotations

import statistics
import time

import numpy as np


def _py_loop_ns(n: int = 1_000_000) -> float:
    t = time.perf_counter()
    s = 0
    for i in range(n):
        s += i * i
    return (time.perf_counter() - t) / n * 1e9


def _numpy_small_op_us(n: int = 100_000) -> float:
    a = np.zeros((1, 12))
    t = time.perf_counter()
    for _ in range(n):
        a * 2.0 + a
    return (time.perf_counter() - t) / n * 1e6


def probe() -> dict[str, float]:
    loop = statistics.median(_py_loop_ns() for _ in range(7))
    small = statistics.median(_numpy_small_op_us() for _ in range(7))
    return {
        "py_loop_ns": round(loop, 1),
        "numpy_small_op_us": round(small, 2),
        "scale_to_reference": round(loop / 100.0, 2),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(probe()))
