"""The flight app's event loop on a CPU of its own (``flightapp --loop-cpu N``).

On a companion computer the thread that must hold 100 Hz is the app's main thread, its
asyncio loop: the filter, the control laws, the fence, the log. MAVSDK's and Zenoh's native
threads carry the messages and may run anywhere; left to the scheduler they share the loop's
core and it waits behind them. :class:`LoopPin` puts the calling thread on one CPU and every
other thread of the process on the CPUs the process had besides it. On a core emulated at
300 ns (the Raspberry Pi class) the whole app missed 25–98 % of its deadlines; its loop alone
there, the libraries on another core, 1.4–9.4 % (``docs/performance.md``,
``docs/hardware.md``).

Linux only: the mask is set thread by thread (``sched_setaffinity`` on each thread id of
``/proc/self/task``). A thread inherits the mask of the thread that starts it, so a thread the
loop starts after :meth:`LoopPin.apply` shares the loop's CPU until the next call: the app
applies it once its libraries are up and again when the formation starts.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable

TASKS = "/proc/self/task"


def cpu_list(cpus: Iterable[int]) -> str:
    """``0-3,6``: a CPU set as the kernel writes one."""
    ordered = sorted(set(cpus))
    runs: list[str] = []
    i = 0
    while i < len(ordered):
        j = i
        while j + 1 < len(ordered) and ordered[j + 1] == ordered[j] + 1:
            j += 1
        runs.append(str(ordered[i]) if i == j else f"{ordered[i]}-{ordered[j]}")
        i = j + 1
    return ",".join(runs)


class LoopPin:
    """The loop's CPU and the others', checked against the mask the process has now
    (``allowed``, for tests). ``ValueError`` (one line) if ``cpu`` is not in it, if it is the
    only CPU in it (the other threads need one more), or off Linux."""

    def __init__(self, cpu: int, allowed: Iterable[int] | None = None) -> None:
        if not hasattr(os, "sched_setaffinity"):
            raise ValueError("pinning threads to CPUs needs Linux")
        mask = set(os.sched_getaffinity(0) if allowed is None else allowed)
        if cpu not in mask:
            raise ValueError(f"CPU {cpu} is not one this process may run on ({cpu_list(mask)})")
        if mask == {cpu}:
            raise ValueError(
                f"CPU {cpu} is the only one this process may run on: the libraries' threads "
                "need another"
            )
        self.cpu = cpu
        self.others = frozenset(mask - {cpu})

    def apply(self) -> int:
        """The calling thread onto :attr:`cpu`, every other thread of the process onto
        :attr:`others`; how many other threads it set (one that ended meanwhile is skipped)."""
        me = threading.get_native_id()
        os.sched_setaffinity(me, {self.cpu})
        moved = 0
        for tid in self._threads():
            if tid == me:
                continue
            try:
                os.sched_setaffinity(tid, self.others)
            except ProcessLookupError:  # ended since the listing
                continue
            moved += 1
        return moved

    @staticmethod
    def _threads() -> list[int]:
        return [int(name) for name in os.listdir(TASKS)]
