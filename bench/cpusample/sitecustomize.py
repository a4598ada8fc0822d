"""CPU-time sampling of every Python process of a run: put this folder on ``PYTHONPATH`` and
name an output folder in ``CPUSAMPLE_DIR``; each process then writes the main thread's
stacks, one line per distinct stack with its count, to ``<program><id>.<pid>.txt`` there
when it exits. Aggregate with ``bench/cpu_profile.py``.

Why not cProfile or py-spy: on two cores shared by nine processes, cProfile's per-call cost
inflates code made of many small calls (the MCAP writer looked 5× dearer than it is), and
py-spy samples wall time, counting a thread that waits for a core as busy on the line where
it was preempted (system calls: a ``time.thread_time()`` call looked like 3 % of an app).
``ITIMER_PROF`` fires every 2 ms of the process's CPU time, so samples fall where CPU goes;
a sample that finds the main thread in ``select`` is CPU spent by another thread (Zenoh's,
MAVSDK's), counted apart. Signals that arrive together merge, so counts are a distribution,
not a total: take totals from ``/proc``. The interpreter takes a signal at its next check
(a call, a loop's jump), so a line's own count includes the numpy work of the lines just
before it that call nothing.
"""

import os

_DIR = os.environ.get("CPUSAMPLE_DIR")
if _DIR:
    import atexit
    import collections
    import signal
    import sys

    _counts: collections.Counter[str] = collections.Counter()

    def _sample(signum, frame):
        stack = []
        while frame is not None:
            code = frame.f_code
            where = code.co_filename.rsplit("/", 2)[-1]
            stack.append(f"{code.co_name} ({where}:{frame.f_lineno})")
            frame = frame.f_back
        _counts[";".join(reversed(stack))] += 1

    def _dump() -> None:
        signal.setitimer(signal.ITIMER_PROF, 0, 0)
        program = os.path.basename(sys.argv[0])
        ids = "".join(a for a in sys.argv[1:3] if a.isdigit())  # flightapp --id N
        path = os.path.join(_DIR, f"{program}{ids}.{os.getpid()}.txt")
        with open(path, "w", encoding="utf-8") as out:
            out.writelines(f"{stack} {n}\n" for stack, n in _counts.items())

    signal.signal(signal.SIGPROF, _sample)
    signal.setitimer(signal.ITIMER_PROF, 0.002, 0.002)
    atexit.register(_dump)
