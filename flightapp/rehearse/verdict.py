"""Which gains pay end to end: lockstep rehearsals over seeds, paired by seed.

    python -m flightapp.rehearse.verdict deploy/rehearsals/p1.yaml --seeds 10 \\
        --cmaes deploy/policies/position_cmaes_formation_p1.json --policies DIR \\
        [--graph GRAPH.yaml] [--duration 20] [--jobs 2] [--out results/verdict-p1.json] \\
        [--reuse docs/verdicts/p1.json]

For each seed ``0 … seeds − 1`` the rehearsal is flown once with each of up to three gain
sources, on the swarm clock (``time: lockstep``: the same seed flies the same flight on any
machine, so the three differ only in their gains):

- ``constants``: the scenario's translational gains (``gains: scenario``);
- ``cmaes``: the scenario with its translational ``k1, k2, k4`` replaced by a CMA-ES result
  file's (``gains: FILE``, ``flightapp --gains``; ``k3`` and the sign boundary stay the
  scenario's), the way the app flies its default gains;
- ``policy:<folder>``: the gain policy in a ``--policies`` folder (its ``position.json`` and
  ``.npz``); ``--policies`` may be given more than once.

The figure of a run is the formation's RMS over its last 10 s, on the world's truth, from the
rehearsal's report; a run in which any app did not complete its mission is counted as failed
and left out of the pairs (the JSON lists it). A run in which the safety monitor landed a
drone early (the fence, lost mocap) completes, and its RMS, over the span every drone flew the
formation, carries the failure; each run records its safety events and that span, and each
source counts its runs with a drone lost so. For every source against ``constants`` it
reports the mean of the per-seed differences and its standard error (the seeds' spread over
√n), the ratio of the means, and whether the difference is beyond twice its standard error;
with ``--cmaes``, every policy is also paired with the CMA-ES constants (the fair baseline).
The rehearsal file's own ``seed`` and ``policy``/``policies`` are overridden; ``--graph``
flies another graph with the same scenario (an eight-drone mission, say).

``--reuse FILE`` takes the runs of an earlier verdict instead of flying them again, for every
(seed, source) whose source flew the same gains, on the same rehearsal, graph and formation
duration: a lockstep run is a function of its inputs, so a source can be added to a verdict
without flying the others again. The same gains are the same bytes (``source_digests``: the
SHA-256 of the CMA-ES file, of the policy folder's ``position.json`` and ``.npz``), wherever
they lie and whatever the source is called: a policy moved into another folder keeps its runs,
one retrained in its folder flies again. (A verdict saved before it recorded digests is matched
by path.) Reused runs say so (``reused_from``); a file that flew something else is refused in
one line. Runs are only as current as the code that flew them: each verdict records
``flown_by``, the SHA-256 of the Python sources of the packages a rehearsal runs
(:data:`FLOWN_PACKAGES`) and of the deploy files and the rehearsal's own scenario, graph and
geofence, and a saved verdict flown by anything else (or saved before it recorded it) is
refused: fly it whole. So is one flown on another kind of CPU (``cpu_kind``,
:func:`flightapp.report.machine.cpu_kind`): a run repeats to the bit on its own kind only,
and across kinds the same gains differ by about half a millimetre a run, as much as the
paired differences' standard errors.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import yaml

from flightapp.config import ConfigError, load_tuned_gains
from flightapp.config import args as args_
from flightapp.config.paths import DEPLOY
from flightapp.config.policy_file import gains_digest
from flightapp.rehearse.config import load_rehearsal
from flightapp.report.machine import cpu_kind
from flightapp.report.results import paired as paired_rows
from flightapp.report.results import source_paths

PROG = "python -m flightapp.rehearse.verdict"


def run_spec(
    base: dict[str, Any], seed: int, source: str, paths: dict[str, Path | None], folder: Path
) -> Path:
    """The rehearsal file of one run."""
    spec = dict(base)
    spec["name"] = f"{base['name']}-{source.replace(':', '-')}-s{seed}"
    spec["seed"] = seed
    spec["time"] = "lockstep"
    spec.pop("policies", None)
    spec["policy"] = source.startswith("policy")
    if spec["policy"]:
        spec["policies"] = str(paths[source])
        spec["gains"] = "default"
    else:
        spec["gains"] = str(paths[source]) if source == "cmaes" else "scenario"
    path = folder / f"{spec['name']}.yaml"
    path.write_text(yaml.safe_dump(spec, sort_keys=False), encoding="utf-8")
    return path


def safety_of(report: dict[str, Any]) -> tuple[dict[str, int], float]:
    """Every drone's safety events added up, and the span all of them flew the formation
    (NaN when the report has no formation: a run whose formation never began reports
    ``"formation": null``)."""
    events: dict[str, int] = {}
    for drone in (report.get("per_drone") or {}).values():
        for kind, n in ((drone.get("health") or {}).get("safety_events") or {}).items():
            events[kind] = events.get(kind, 0) + int(n)
    span = (report.get("formation") or {}).get("duration_s")
    return events, math.nan if span is None else float(span)


def fly_one(spec: Path, out: Path, timeout_s: float, duration_s: float) -> dict[str, Any]:
    """One rehearsal, as its CLI reports it: the last-10 s RMS, or why there is none."""
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out", str(out),
             "-q", "--no-figures"],
            capture_output=True, text=True, timeout=timeout_s,
        )  # fmt: skip
    except subprocess.TimeoutExpired:
        return {"ok": False, "why": f"no result after {timeout_s:.0f} s"}
    try:
        result = json.loads(proc.stdout)
    except json.JSONDecodeError:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"ok": False, "why": f"exit {proc.returncode}: {last}"}
    codes = result.get("exit_codes", {})
    try:
        rms = float(result["report"]["total"]["tracking"]["rms_last10s_m"])
    except (KeyError, TypeError, ValueError):
        rms = math.nan
    ok = proc.returncode == 0 and all(c == 0 for c in codes.values()) and math.isfinite(rms)
    run: dict[str, Any] = {"ok": ok, "rms_last10s_m": rms, "exit_codes": codes}
    events, span = safety_of(result.get("report") or {})
    run |= {"safety_events": events, "formation_s": span,
            "drone_lost": not span >= duration_s - 1.0}  # fmt: skip
    if not ok:
        run["why"] = "; ".join(result.get("diagnosis", [])) or f"exit {proc.returncode}"
    return run


def paired(a: Sequence[float], b: Sequence[float]) -> dict[str, float | bool | int]:
    """``b − a`` over the pairs (the results tables' :func:`~flightapp.report.results.paired`):
    mean, standard error (NaN for one pair), the ratio of the means."""
    rows = [{"controller": name, "seed": k, "v": v}
            for name, values in (("a", a), ("b", b)) for k, v in enumerate(values)]  # fmt: skip
    if len(a) != len(b):
        raise ValueError(f"paired: {len(a)} against {len(b)} values")
    mean, se, n = paired_rows(rows, "b", "a", key="v")
    se = se if n > 1 else math.nan
    ratio = statistics.fmean(b) / statistics.fmean(a) if n else math.nan
    return {"pairs": n, "mean_diff_m": mean, "se_m": se, "ratio": ratio,
            "beyond_2se": bool(n > 1 and abs(mean) > 2 * se)}  # fmt: skip


FLOWN_PACKAGES = ("flightapp", "mock_px4", "comms", "estimation")
ROOT = DEPLOY.parent


def flown_by(files: Sequence[Path], root: Path = ROOT) -> str:
    """What flies a rehearsal besides its gains, as a SHA-256: every Python source of
    :data:`FLOWN_PACKAGES`, every YAML file under ``deploy/`` but the policies, and ``files``
    (the rehearsal's own, its scenario, graph and geofence, wherever they lie). A lockstep run
    is a function of these and its gains; two verdicts with the same digest flew the same."""
    digest = hashlib.sha256()
    sources = [f for pkg in FLOWN_PACKAGES for f in sorted((root / pkg).rglob("*.py"))]
    deploy = sorted(f for f in (root / "deploy").rglob("*.yaml") if "policies" not in f.parts)
    for f in [*sources, *deploy, *(Path(f).resolve() for f in files)]:
        # named relative to the root, so a clone elsewhere digests the same
        name = f.relative_to(root) if f.is_relative_to(root) else f
        digest.update(str(name).encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()


def reusable(
    path: Path,
    rehearsal: Path,
    graph: str,
    duration_s: float,
    flying: dict[str, str],
    digests: dict[str, str],
    code: str,
) -> dict[tuple[int, str], dict[str, Any]]:
    """The runs of the saved verdict ``path`` that this verdict would fly the same way: on
    the same code and deploy files (``flown_by`` equal to ``code``) and the same kind of CPU,
    by the gains' digests, or by path in a verdict saved before it had them."""
    here = cpu_kind()
    try:
        old = json.loads(path.read_text(encoding="utf-8"))
        same = {
            "rehearsal": Path(old["rehearsal"]).resolve() == rehearsal.resolve(),
            "graph": Path(old["graph"]).resolve() == Path(graph).resolve(),
            "duration": float(old["duration_s"]) == duration_s,
            "code or deploy files (flown_by)": old.get("flown_by") == code,
            f"kind of CPU (cpu_kind {old.get('cpu_kind')}, here {here})":
                old.get("cpu_kind") == here,
        }  # fmt: skip
        runs = [(int(r["seed"]), str(r["source"]), r) for r in old["runs"]]
        paths = source_paths(old)
        saved_digests = old.get("source_digests")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise args_.UsageError(f"argument --reuse: {path} is not a saved verdict ({exc})") from None
    differ = [what for what, ok in same.items() if not ok]
    if differ:
        raise args_.UsageError(
            f"argument --reuse: {path} flew another {' and '.join(differ)}; fly it whole"
        )
    if saved_digests is None:  # saved before the digests: the same path
        return {
            (seed, src): {**run, "reused_from": str(path)}
            for seed, src, run in runs
            if src in flying and paths.get(src) == flying[src]
        }
    return {
        (seed, src): {**run, "reused_from": str(path)}
        for seed, saved, run in runs
        for src, digest in digests.items()
        if saved_digests.get(saved) == digest
    }


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("rehearsal", type=args_.path)
    p.add_argument("--seeds", type=args_.integer(1, 1000), default=10)
    p.add_argument("--cmaes", type=args_.path, help="a CMA-ES result file (flightapp.train.cmaes)")
    p.add_argument("--policies", type=args_.path, action="append", default=[],
                   help="a folder with position.json/.npz (repeatable)")  # fmt: skip
    p.add_argument("--graph", type=args_.path, help="fly this graph instead of the file's")
    p.add_argument("--duration", type=args_.duration(3600.0), default=20.0,
                   help="formation seconds per run (the RMS is over its last 10 s)")  # fmt: skip
    p.add_argument("--jobs", type=args_.integer(1, 16), default=1, help="rehearsals at once")
    p.add_argument("--out", type=args_.output_file, help="the JSON (default: stdout only)")
    p.add_argument("--logs", type=args_.output_dir, help="keep every run's logs here")
    p.add_argument(
        "--reuse", type=args_.path, help="a saved verdict whose runs of the same gains are taken"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        rehearsal = load_rehearsal(args.rehearsal)  # checked whole before any flight
        for what, path in [("cmaes", args.cmaes), *(("policies", f) for f in args.policies)]:
            if path is not None and not path.exists():
                raise args_.UsageError(f"argument --{what}: no such file or folder: {path}")
        if args.cmaes is not None:
            load_tuned_gains(args.cmaes)
    except (args_.UsageError, ConfigError) as exc:
        return args_.fail(PROG, exc)
    policies = {f"policy:{f.resolve().name}": f.resolve() for f in args.policies}
    sources = ["constants", *(["cmaes"] if args.cmaes else []), *policies]
    flying = {"constants": "", **{src: str(f) for src, f in policies.items()}}
    if args.cmaes is not None:
        flying["cmaes"] = str(args.cmaes.resolve())
    base = yaml.safe_load(rehearsal.path.read_text(encoding="utf-8"))
    base["graph"] = str((args.graph or rehearsal.graph_path).resolve())
    base["scenario"] = str(rehearsal.scenario_path)
    base["geofence"] = str(rehearsal.geofence_path)
    base["duration_s"] = args.duration
    try:
        digests = {src: gains_digest(path) for src, path in flying.items()}
        code = flown_by([rehearsal.path, rehearsal.scenario_path, rehearsal.geofence_path,
                         Path(base["graph"])])  # fmt: skip
        kept = {} if args.reuse is None else reusable(
            args.reuse, rehearsal.path, base["graph"], args.duration, flying, digests, code
        )  # fmt: skip
    except OSError as exc:  # a policy folder without its position.json / .npz
        return args_.fail(PROG, f"argument --policies: {exc.strerror}: {exc.filename}")
    except args_.UsageError as exc:
        return args_.fail(PROG, exc)
    with tempfile.TemporaryDirectory(prefix="verdict-") as tmp_name:
        tmp = Path(tmp_name)
        paths: dict[str, Path | None] = dict(policies)
        if args.cmaes is not None:
            paths["cmaes"] = args.cmaes.resolve()
        jobs = [(seed, source) for seed in range(args.seeds) for source in sources]
        to_fly = [job for job in jobs if job not in kept]
        specs = {job: run_spec(base, *job, paths, tmp) for job in to_fly}
        for spec in specs.values():  # every run's file loads before the first flies
            load_rehearsal(spec)
        timeout = 60.0 * (args.duration + 60.0)
        with ThreadPoolExecutor(args.jobs) as pool:
            logs = args.logs or tmp
            logs.mkdir(parents=True, exist_ok=True)
            futures = {job: pool.submit(fly_one, specs[job], logs / specs[job].stem, timeout,
                                        args.duration)
                       for job in to_fly}  # fmt: skip
            runs = {**kept, **{job: f.result() for job, f in futures.items()}}
    report: dict[str, Any] = {
        "command": f"{PROG} " + " ".join(sys.argv[1:] if argv is None else argv),
        "rehearsal": str(rehearsal.path), "graph": base["graph"], "seeds": args.seeds,
        "duration_s": args.duration, "flown_by": code, "cpu_kind": cpu_kind(),
        "source_paths": flying,
        "source_digests": digests,
        "runs": [{**runs[(s, src)], "seed": s, "source": src} for s, src in jobs],
    }  # fmt: skip
    good = {
        src: {s: runs[(s, src)]["rms_last10s_m"] for s in range(args.seeds) if runs[(s, src)]["ok"]}
        for src in sources
    }
    report["sources"] = {
        src: {"flown": args.seeds, "completed": len(v),
              "rms_mean_m": statistics.fmean(v.values()) if v else math.nan,
              "rms_median_m": statistics.median(v.values()) if v else math.nan,
              "runs_with_a_drone_lost": sum(bool(runs[(s, src)].get("drone_lost"))
                                            for s in range(args.seeds))}
        for src, v in good.items()
    }  # fmt: skip
    references = ["constants", *(["cmaes"] if args.cmaes else [])]
    for ref in references:
        for src in sources[sources.index(ref) + 1 :]:
            both = sorted(set(good[ref]) & set(good[src]))
            a = [good[ref][s] for s in both]
            report[f"{src}_vs_{ref}"] = paired(a, [good[src][s] for s in both])
    text = json.dumps(report, indent=2, allow_nan=True).replace("NaN", "null")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n", encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
