"""``report.md``: the metrics of ``metrics.json`` as tables, and links to the figures."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

# The report's figures, by key (``flightapp.report.figures`` draws them; matplotlib is
# imported only to draw: a report without figures, the suite's flights, skips 1 s of it).
FIGURES = {
    "fig15": "fig15_consensus_error.png",
    "fig16": "fig16_formation_3d.png",
    "fig17": "fig17_observer.png",
    "fig18": "fig18_gains.png",
}
FIGURE_TITLES = {
    "fig15": "Fig. 15 — consensus error ‖e_i‖",
    "fig16": "Fig. 16 — 3-D formation",
    "fig17": "Fig. 17 — observer outputs z3",
    "fig18": "Fig. 18 — gains k1, k2, k4",
}


def _num(value: Any, fmt: str = ".4g", scale: float = 1.0) -> str:
    if value is None:
        return "—"
    return format(value * scale, fmt)


def _counts(counts: Mapping[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in counts.items()) or "—"


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return lines + ["| " + " | ".join(row) + " |" for row in rows]


def _consensus_row(name: str, c: Mapping[str, Any] | None) -> list[str]:
    if c is None:
        return [name, *["—"] * 5]
    return [
        name,
        *(_num(c[k]) for k in ("l2", "l1", "mse", "ev")),
        _num(c["convergence_time_s"], ".2f"),
    ]


def _tracking_row(name: str, t: Mapping[str, Any]) -> list[str]:
    return [
        name,
        t["position_source"],
        *(_num(t[k], ".1f", 100.0) for k in ("rms_m", "rms_last10s_m", "max_m")),
    ]


def _health_row(name: str, h: Mapping[str, Any], log: Mapping[str, Any]) -> list[str]:
    return [
        name,
        f"{h['deadline_misses']} / {h['periods']}",
        _num(h["compute_p99_s"], ".2f", 1e3),
        _num(h["neighbour_age_p99_s"], ".1f", 1e3),
        _counts(h["safety_events"]),
        _counts(h["gain_fallbacks"]),
        str(log["last_phase"] or "—"),
        "yes" if log["complete"] else "**no**",
    ]


def render(metrics: Mapping[str, Any], logdir: Path, figures: bool = True) -> str:
    """The whole report as Markdown; figure links are relative (the PNGs sit beside it),
    and there are none without ``figures``."""
    per = metrics["per_drone"]
    total = metrics["total"]
    lines = [f"# Flight report: {logdir}", ""]
    f = metrics["formation"]
    if f is None:
        lines += ["No formation phase (no `/control` records with t_mission ≥ 0).", ""]
    else:
        lines += [
            f"Formation phase: t_mission {f['t_start_s']:.2f}–{f['t_end_s']:.2f} s "
            f"({f['samples']} samples of {f['dt_s'] * 1e3:.1f} ms, drones "
            f"{', '.join(map(str, f['drones']))}), common to every drone; logs with "
            "t_mission ≥ 0 up to the first land/done/abort.",
            "",
        ]
    lines += [
        "## Consensus error (Table 6)",
        "",
        "L2 = Σ∫‖e‖₂dt, L1 = Σ∫‖e‖₁dt, MSE, EV as in docs/equations.md §12; convergence: "
        f"every ‖e_i‖ stays below {metrics['threshold_m']:g} m from then on (t_mission, s).",
        "",
        *_table(
            ("drone", "L2", "L1", "MSE", "EV", "convergence (s)"),
            [_consensus_row(i, per[i]["consensus"]) for i in per]
            + [_consensus_row("**total**", total["consensus"])],
        ),
        "",
        "## Formation tracking error pos − target (cm)",
        "",
        "pos from the mock's ground truth where a truth log exists, else from the filter "
        "estimate (column *source*).",
        "",
        *_table(
            ("drone", "source", "RMS", "RMS last 10 s", "max ‖·‖"),
            [_tracking_row(i, per[i]["tracking"]) for i in per]
            + [_tracking_row("**all**", total["tracking"])],
        ),
        "",
        "## Health (whole flight)",
        "",
        *_table(
            (
                "drone",
                "deadline misses",
                "compute p99 (ms)",
                "neighbour age p99 (ms)",
                "safety events",
                "gain fallbacks (periods)",
                "last phase",
                "log closed",
            ),
            [_health_row(i, per[i]["health"], per[i]["log"]) for i in per],
        ),
        "",
    ]
    if metrics["warnings"]:
        lines += ["## Warnings", "", *(f"- {w}" for w in metrics["warnings"]), ""]
    if not figures:
        return "\n".join([*lines, "No figures were drawn (`--no-figures`).", ""])
    lines += ["## Figures", ""]
    for key, name in FIGURES.items():
        lines += [f"### {FIGURE_TITLES[key]}", "", f"![{FIGURE_TITLES[key]}]({name})", ""]
    return "\n".join(lines)
