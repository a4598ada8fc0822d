"""Regenerate ``docs/results.md``: every available controller on s1 and s2 over seeds
0–9 (Tables 3/4), the paired DRL verdict, cost surfaces (Fig. 3b/4b) and gains over time
(Fig. 18), with figures under ``docs/figures/``, and the end-to-end verdicts saved in
``docs/verdicts/`` (``flightapp.rehearse.verdict --out``: lockstep rehearsals are too long to
fly on every regeneration, so their JSON is kept and rendered).

    .venv/bin/python -m flightapp.report.results [--seeds 0-9] [--jobs 2] [--out docs/results.md]
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.config import args as args_
from flightapp.config import load_scenario
from flightapp.config.paths import APP_GAINS, APP_POLICIES, shown
from flightapp.config.policy_file import gains_digest
from flightapp.sim import controllers
from flightapp.sim.compare import compare_table, run_many

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ("s1", "s2")
FIGURES = ROOT / "docs" / "figures"
VERDICTS = ROOT / "docs" / "verdicts"


def end_to_end(folder: Path) -> list[str]:
    """A table per saved verdict of ``flightapp.rehearse.verdict``: each gain source's
    last-10 s formation RMS over the seeds, and its paired difference from the constants."""
    files = sorted(folder.glob("*.json"))
    if not files:
        return []
    lines = [
        "## End to end: lockstep rehearsals",
        "",
        "Each gain source flies the same seeds of a rehearsal on the swarm clock (the mock",
        "world, the mock firmware, every flight app), so a seed's runs differ only in their",
        "gains. Figure: the formation's RMS over the last 10 s of the formation on the",
        "world's truth, over the span every drone flew it: a drone the safety monitor landed",
        'early (the fence, lost mocap) is counted in "drone lost" and its run\'s RMS carries',
        "the failure. A run in which an app did not complete its mission is not paired.",
        "The last column pairs only the seeds on which both sources flew the whole formation",
        "(one lost drone moves a mean by more than the gains do).",
        "",
    ]
    for path in files:
        v = json.loads(path.read_text(encoding="utf-8"))
        by: dict[str, list[float]] = {}
        for run in v["runs"]:
            if run["ok"]:
                by.setdefault(run["source"], []).append(100.0 * run["rms_last10s_m"])
        whole = _whole_runs(v)
        lines += [
            f"### {Path(v['graph']).stem}: {v['seeds']} seeds, {v['duration_s']:g} s of formation",
            "",
            f"`{v['command']}`",
            "",
            *_legend(v),
            "| gains | completed | drone lost | RMS last 10 s (cm), mean ± std | median "
            "| vs constants (cm), paired ± s.e. | ratio | verdict "
            "| vs constants, whole formations (cm) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]  # fmt: skip
        for source, info in v["sources"].items():
            cm = by.get(source, [])
            spread = (
                f"{statistics.fmean(cm):.2f} ± {statistics.stdev(cm):.2f}" if len(cm) > 1 else "—"
            )
            pair = v.get(f"{source}_vs_constants")
            if pair is None or not pair["pairs"]:
                diff, ratio, word = "—", "—", "(the reference)" if source == "constants" else "—"
            else:
                se = pair["se_m"]
                diff = (
                    f"{100 * pair['mean_diff_m']:+.2f} ± {100 * se:.2f}"
                    if se is not None and math.isfinite(se)
                    else "—"
                )
                ratio = f"{pair['ratio']:.2f}"
                word = (
                    ("**lower**" if pair["mean_diff_m"] < 0 else "**higher**")
                    if pair["beyond_2se"]
                    else "no difference beyond noise"
                )
            done = f"{info['completed']}/{info['flown']}"
            lost = info.get("runs_with_a_drone_lost", "—")
            median = f"{statistics.median(cm):.2f}" if cm else "—"
            kept = "—"
            if source != "constants":
                d, se_cm, n = paired(whole, source, "constants", key="rms_cm")
                if n > 1:
                    beyond = abs(d) > 2 * se_cm
                    kept = f"{d:+.2f} ± {se_cm:.2f} ({n} seeds)" + (
                        (" **lower**" if d < 0 else " **higher**") if beyond else ""
                    )
            cells = (f"`{source}`", done, lost, spread, median, diff, ratio, word, kept)
            lines.append("| " + " | ".join(str(c) for c in cells) + " |")
        lines += ["", *_against_cmaes(v, whole)]
    return lines


def _whole_runs(v: dict[str, Any]) -> list[dict[str, Any]]:
    """A verdict's completed runs in which no drone was landed early, as :func:`paired` rows
    (``rms_cm``)."""
    return [
        {"controller": r["source"], "seed": r["seed"], "rms_cm": 100.0 * r["rms_last10s_m"]}
        for r in v["runs"]
        if r["ok"] and not r.get("drone_lost", False)
    ]


def _against_cmaes(v: dict[str, Any], whole: list[dict[str, Any]]) -> list[str]:
    """Each policy against the CMA-ES constants (the fair baseline), on every seed both
    completed and on the whole formations, from a verdict's ``<policy>_vs_cmaes`` pairs."""
    lines = []
    for source in v["sources"]:
        pair = v.get(f"{source}_vs_cmaes")
        if pair is None or pair["pairs"] < 2 or pair["se_m"] is None:
            continue
        d, se_cm, n = paired(whole, source, "cmaes", key="rms_cm")
        kept = f"; on the {n} whole formations {d:+.2f} ± {se_cm:.2f} cm" if n > 1 else ""
        beyond = "beyond" if pair["beyond_2se"] else "within"
        lines.append(
            f"- `{source}` against `cmaes`: {100 * pair['mean_diff_m']:+.2f} ± "
            f"{100 * pair['se_m']:.2f} cm over {pair['pairs']} seeds ({beyond} twice its "
            f"standard error), ratio {pair['ratio']:.2f}{kept}."
        )
    return [*lines, ""] if lines else []


def source_paths(report: dict[str, Any]) -> dict[str, str]:
    """What each source of a saved verdict flew: the CMA-ES file or the policy folder,
    resolved (``""`` for the constants); from its ``source_paths``, or, in a file written
    before it had them, from its command (a ``policy:<name>`` source per ``--policies``)."""
    if "source_paths" in report:
        return dict(report["source_paths"])
    words = str(report.get("command", "")).split()
    given = [(w, words[i + 1]) for i, w in enumerate(words[:-1]) if w in ("--cmaes", "--policies")]
    out = {"constants": ""}
    for flag, path in given:
        resolved = Path(path).resolve()
        out["cmaes" if flag == "--cmaes" else f"policy:{resolved.name}"] = str(resolved)
    return out


def gains_of(v: dict[str, Any]) -> dict[str, tuple[str, str]]:
    """Each source of a saved verdict as ``(key, path)``: the key is the digest of the gains it
    flew (``source_digests``, :func:`~flightapp.config.policy_file.gains_digest`), so a file
    retrained in place is another source; in a verdict saved before it had digests, the path
    (``"path:…"``), which pairs with no digest. The constants are ``"constants"`` in both."""
    digests = v.get("source_digests") or {}
    return {
        name: (digests.get(name, "constants" if not path else f"path:{path}"), path)
        for name, path in source_paths(v).items()
    }


def _default_key(default: Path | None) -> str:
    """The key (:func:`gains_of`) of the gains the app flies by default: ``"constants"``
    (``None``: the scenario's), their digest, or their path where they cannot be read."""
    if default is None:
        return "constants"
    try:
        return gains_digest(default)
    except OSError:
        return f"path:{default.resolve()}"


def shipped_default(folder: Path, default: Path | None, scenario: str = "p1") -> list[str]:
    """Which gains won end to end over every saved verdict, and whether the flight app flies
    them by default on ``scenario``'s scenario (the verdicts' own). A source is the gains it
    flew (the digest of its CMA-ES file or policy folder, :func:`gains_of`), so it pairs
    across verdicts whatever it was called and wherever it lay; only sources in every verdict
    are ranked, first by runs in which the safety monitor landed a drone early (a lost drone
    is the failure a user sees), then by the mean of the verdicts' mean RMS."""
    verdicts = [json.loads(p.read_text(encoding="utf-8")) for p in sorted(folder.glob("*.json"))]
    if not verdicts:
        return []
    default_key = _default_key(default)
    per: dict[str, list[tuple[int, float]]] = {}
    where: dict[str, str] = {} if default is None else {default_key: str(default.resolve())}
    for v in verdicts:
        for name, (key, path) in gains_of(v).items():
            info = v["sources"].get(name)
            if info is not None:
                where.setdefault(key, path)
                per.setdefault(key, []).append(
                    (int(info.get("runs_with_a_drone_lost", 0)), float(info["rms_mean_m"]))
                )
    ranked = sorted(
        (k for k, rows in per.items() if len(rows) == len(verdicts)),
        key=lambda k: (sum(n for n, _ in per[k]), statistics.fmean(m for _, m in per[k])),
    )
    if not ranked:
        return []

    def label(key: str) -> str:
        return "the scenario's constant gains" if key == "constants" else f"`{shown(where[key])}`"

    lines = [
        "## The shipped default",
        "",
        f"On {scenario}'s scenario the flight app flies {label(default_key)} unless told "
        "otherwise (`flightapp --gains FILE`, `--scenario-gains`, `--policies DIR`; a "
        "rehearsal's `gains:` and `policy:`); a scenario without a default of its own flies "
        "its own constants. Over the saved verdicts "
        f"({', '.join(Path(v['graph']).stem for v in verdicts)}), the gains flown in every "
        "one (the same bytes: a file retrained in place is another source), ranked by runs in "
        "which a drone was landed early, then by mean RMS:",
        "",
        "| rank | gains | runs with a drone lost | mean RMS per verdict (cm) |",
        "|---|---|---|---|",
    ]
    for i, k in enumerate(ranked, 1):
        lost = sum(n for n, _ in per[k])
        rms = ", ".join(f"{100 * m:.2f}" for _, m in per[k])
        lines.append(f"| {i} | {label(k)} | {lost} | {rms} |")
    lines.append("")
    if ranked[0] == default_key:
        lines.append(f"The default is first: {label(default_key)}.")
    elif default_key in ranked:
        ship = _how_to_ship(ranked[0], where.get(ranked[0], ""))
        lines.append(f"**The default is not first**: {label(ranked[0])} is. {ship}")
    else:
        lines.append(f"**The default {label(default_key)} is not in every verdict**: fly it.")
    lines += ["", *_by_how_much(verdicts, default_key, label(default_key)), ""]
    return lines


def _how_to_ship(key: str, path: str) -> str:
    """What flying ``key``'s gains (at ``path``) by default takes, by the kind of source:
    the constants, a CMA-ES result file or a policy folder."""
    if key == "constants":
        return (
            "To fly the constants by default: no entry for the scenario in `APP_GAINS` and "
            "`APP_POLICIES = None` in `flightapp/config/paths.py`."
        )
    if Path(path).suffix == ".json":
        return (
            "To fly it by default: the scenario's entry in `APP_GAINS` in "
            "`flightapp/config/paths.py` (with `APP_POLICIES = None`); rehearsal files with "
            "`gains: default` follow it."
        )
    return (
        "To fly it by default: `APP_POLICIES` in `flightapp/config/paths.py` and "
        "`policy: true` in the rehearsal files."
    )


def _by_how_much(verdicts: list[dict[str, Any]], default_key: str, shown_as: str) -> list[str]:
    """Every other source's paired difference from the default in each verdict, over every
    seed and over the whole formations."""
    lines = [f"By how much the others differ from {shown_as} (paired by seed, ± s.e.):", ""]
    for v in verdicts:
        name = next((n for n, (k, _) in gains_of(v).items() if k == default_key), None)
        if name is None:
            continue
        pairs = [(other, name, f"`{other}`") for other in v["sources"] if other != name]
        parts = [t for t in (_pair_text(v, *pair) for pair in pairs) if t is not None]
        if parts:
            lines.append(f"- {Path(v['graph']).stem}: " + "; ".join(parts) + ".")
    return lines


def _pair_text(v: dict[str, Any], name: str, ref: str, what: str) -> str | None:
    """``name − ref`` in a verdict as ``what ±…``, over every seed (its ``<name>_vs_<ref>``
    pair, or ``<ref>_vs_<name>`` turned round) and the whole formations; None where it has
    fewer than two pairs."""
    pair, sign = v.get(f"{name}_vs_{ref}"), 1.0
    if pair is None:
        pair, sign = v.get(f"{ref}_vs_{name}"), -1.0
    if pair is None or pair["pairs"] < 2 or pair["se_m"] is None:
        return None
    d, se, n = paired(_whole_runs(v), name, ref, key="rms_cm")
    kept = f", {d:+.2f} ± {se:.2f} cm on the {n} whole formations" if n > 1 else ""
    return (
        f"{what} {100 * sign * pair['mean_diff_m']:+.2f} ± {100 * pair['se_m']:.2f} cm "
        f"over {pair['pairs']} seeds{kept}"
    )


def _legend(v: dict[str, Any]) -> list[str]:
    """What each source flew (:func:`source_paths`): the CMA-ES file or the policy folder."""
    paths = source_paths(v)
    if any(src not in paths for src in v["sources"]):
        return []
    lines = ["- `constants`: the scenario's translational gains;"]
    for name in v["sources"]:
        if name != "constants":
            what = "the CMA-ES constants of" if name == "cmaes" else "the position policy in"
            lines.append(f"- `{name}`: {what} `{shown(paths[name])}`;")
    return [*lines, ""]


def _ratios(rows: list[dict[str, Any]], reference: str) -> str:
    """Mean L2 of each controller divided by the reference controller's mean L2."""
    names = list(dict.fromkeys(r["controller"] for r in rows))
    means = {n: float(np.nanmean([r["l2"] for r in rows if r["controller"] == n])) for n in names}
    parts = [f"`{n}` {means[n] / means[reference]:.2f}" for n in names]
    return f"Mean L2 relative to `{reference}`: " + ", ".join(parts) + "."


def paired(rows: list[dict[str, Any]], a: str, b: str, key: str = "l2") -> tuple[float, float, int]:
    """Mean and standard error of ``key(a) − key(b)`` over the seeds both ran (paired)."""
    by_seed = {(r["controller"], r["seed"]): r[key] for r in rows}
    seeds = sorted({s for (c, s) in by_seed if c == a} & {s for (c, s) in by_seed if c == b})
    d = np.array([by_seed[(a, s)] - by_seed[(b, s)] for s in seeds], dtype=float)
    if d.size == 0:
        return float("nan"), float("nan"), 0
    return float(d.mean()), float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0, d.size


def verdict(rows: list[dict[str, Any]]) -> list[str]:
    """Plain statements about the DRL controllers, from paired per-seed differences."""
    names = {r["controller"] for r in rows}
    out = []
    for a, b in (
        ("proposed", "fntsmc"),
        ("proposed", "fntsmc-ftdo"),
        ("proposed", "fntsmc-ftdo-tuned"),
        ("fntsmc-drl", "fntsmc"),
        ("formation-policy", "cmaes-formation"),
        ("formation-policy", "fntsmc-ftdo"),
        ("cmaes-formation", "fntsmc-ftdo"),
    ):
        if a not in names or b not in names:
            continue
        mean_a = float(np.mean([r["l2"] for r in rows if r["controller"] == a]))
        mean_b = float(np.mean([r["l2"] for r in rows if r["controller"] == b]))
        diff, se, n = paired(rows, a, b)
        if abs(diff) <= 2.0 * se:
            word = "no difference beyond noise"
        elif diff < 0:
            word = "lower"
        else:
            word = "higher"
        out.append(
            f"- `{a}` vs `{b}`: L2 ratio {mean_a / mean_b:.2f}; paired difference "
            f"{diff:+.3f} ± {se:.3f} (s.e., {n} seeds): **{word}**."
        )
    return out


def drl_figures(scenario_path: Path) -> list[str]:
    """Cost surfaces and one gains-over-time figure, if the policies are shipped."""
    from flightapp.sim.plots import plot_gains
    from flightapp.sim.runner import simulate

    scenario = load_scenario(scenario_path)
    if controllers.get("proposed").unavailable(scenario):
        return ["No DRL policy is shipped in `deploy/policies/`, so there is no DRL section."]
    from flightapp.train.evaluate import plot_surfaces, summary_line, surfaces_for

    FIGURES.mkdir(parents=True, exist_ok=True)
    lines = ["## DRL: cost surfaces and gains", ""]
    policy_dir = controllers.position_policy_path(scenario).parent
    for loop in ("attitude", "position"):
        surfaces = surfaces_for(scenario, loop, policy_dir)
        png = FIGURES / f"cost_surface_{loop}.png"
        plot_surfaces(loop, surfaces, png)
        lines += [
            f"![{loop} cost surface](figures/{png.name})",
            "",
            summary_line(loop, surfaces),
            "",
        ]
    r = simulate(scenario, "proposed", 0)
    png = FIGURES / "gains_proposed_s1_seed0.png"
    plot_gains(r, png)
    lines += [f"![gains over time](figures/{png.name})", ""]
    return lines


def build(seeds: list[int], jobs: int) -> str:
    started = time.perf_counter()
    sections = [
        "# Simulation results",
        "",
        "Regenerate with `.venv/bin/python -m flightapp.report.results` (or `make results`).",
        "Every controller runs on the same seeded disturbance draws (one sine per drone and",
        "axis: force amplitude U(0, 1) N, torque U(0, 0.01) N·m, period U(2, 4) s, random",
        "phase) and the same mass-change schedule (docs/equations.md §11). Gains are those",
        "recorded in `deploy/scenarios/*.yaml`; `deploy/README.md` says how they were chosen. The",
        "neighbour command `u_j` in Λ_i0 is the one sent one period earlier, as on the vehicle.",
        "Integrals are over the consensus error, in s·m (compare ratios with the paper, whose",
        "L1/L2 columns are scaled sums over samples). Verdicts compare paired per-seed",
        "differences with twice their standard error. What each policy contributes, and why",
        "`fntsmc-drl` and the CMA-ES constants do not carry over, is in",
        "`deploy/policies/README.md`.",
        "",
    ]
    for name in SCENARIOS:
        path = ROOT / "deploy" / "scenarios" / f"{name}.yaml"
        scenario = load_scenario(path)
        names = controllers.available(scenario)
        rows = run_many(path, names, seeds, jobs=jobs)
        sections += [f"## {name}", "", compare_table(scenario, rows, seeds), ""]
        sections += [_ratios(rows, "fntsmc-ftdo"), ""]
        sections += [*verdict(rows), ""]
    sections += drl_figures(ROOT / "deploy" / "scenarios" / "s1.yaml")
    sections += end_to_end(VERDICTS)
    # every verdict flies p1's scenario (deploy/rehearsals/p1.yaml, on its graph or eight's)
    sections += shipped_default(VERDICTS, APP_POLICIES or APP_GAINS.get("p1"))
    elapsed = time.perf_counter() - started
    sections += [
        f"_Generated in {elapsed:.0f} s on {platform.machine()}, "
        f"Python {platform.python_version()}._",
        "",
    ]
    return "\n".join(sections)


PROG = "python -m flightapp.report.results"


def build_parser() -> argparse.ArgumentParser:
    parser = args_.Parser(prog=PROG, description="Regenerate docs/results.md")
    parser.add_argument("--seeds", type=args_.seed_list, default="0-9")
    parser.add_argument("--jobs", type=args_.integer(1, 256), default=2)
    parser.add_argument("--out", type=args_.output_file, default=ROOT / "docs" / "results.md")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except args_.UsageError as exc:
        return args_.fail(PROG, exc)
    text = build(args.seeds, args.jobs)
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text, encoding="utf-8")
    except OSError as exc:
        return args_.fail(PROG, f"argument --out: cannot write {args.out} ({exc.strerror})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
