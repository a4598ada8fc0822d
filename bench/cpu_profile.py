"""Where a run's CPU went, from the samples of ``bench/cpusample`` (see its docstring).

    mkdir /tmp/s && PYTHONPATH=bench/cpusample CPUSAMPLE_DIR=/tmp/s \\
        .venv/bin/flightapp-rehearse REHEARSAL.yaml --out /tmp/r --no-figures
    .venv/bin/python bench/cpu_profile.py /tmp/s/flightapp[0-9]*.txt --top 40

Prints the share of the main thread's active samples under each function (inclusive, by
function and file) and on each line (self), with imports apart: a short rehearsal's
processes spend a large share of their CPU importing.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("files", nargs="+", type=Path, help="sample files of bench/cpusample")
    p.add_argument("--top", type=int, default=40, help="rows of each table")
    args = p.parse_args(argv)
    inclusive: collections.Counter[str] = collections.Counter()
    own: collections.Counter[str] = collections.Counter()
    idle = imports = active = 0
    for path in args.files:
        for line in path.read_text(encoding="utf-8").splitlines():
            stack, _, count = line.rpartition(" ")
            n, frames = int(count), stack.split(";")
            if frames[-1].startswith("select ("):
                idle += n  # the main thread waits: another thread's CPU
                continue
            if any(f.startswith("_find_and_load ") for f in frames):
                imports += n
                continue
            active += n
            for key in {f.split(":")[0] + ")" for f in frames}:
                inclusive[key] += n
            own[frames[-1]] += n
    total = active + imports
    if not total:
        print("no samples")
        return 1
    print(f"main thread: {total} samples, {100 * imports / total:.1f} % importing; "
          f"{idle} more while it waited (other threads' CPU)")  # fmt: skip
    for title, table in (("inclusive, after imports", inclusive), ("self, by line", own)):
        print(f"--- {title}")
        for key, n in table.most_common(args.top):
            print(f"{100 * n / active:5.1f} %  {key}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
