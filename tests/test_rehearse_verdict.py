"""The end-to-end verdict's pieces (``flightapp.rehearse.verdict``): the runs it builds, the
CMA-ES gains it flies, the paired statistics, and its one-line errors. (Its flights are
rehearsals, which tests/test_rehearsal*.py fly; here none is flown.)"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flightapp.config import load_scenario, load_tuned_gains, with_tuned_gains
from flightapp.config.paths import shown
from flightapp.config.policy_file import gains_digest
from flightapp.rehearse import verdict
from flightapp.rehearse.config import load_rehearsal
from flightapp.report.machine import cpu_kind

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
TUNED = DEPLOY / "policies" / "position_cmaes_formation_s1.json"


def test_a_cmaes_file_flies_its_k1_k2_k4_and_keeps_the_rest() -> None:
    own = load_scenario(DEPLOY / "scenarios" / "p1.yaml")
    flown = with_tuned_gains(own, TUNED)
    tuned = load_tuned_gains(TUNED)
    t, o = flown.spec.control.translational, own.spec.control.translational
    for k in ("k1", "k2", "k4"):
        np.testing.assert_array_equal(np.asarray(getattr(t, k)), np.asarray(getattr(tuned, k)))
        assert not np.array_equal(np.asarray(getattr(t, k)), np.asarray(getattr(o, k)))
    assert t.k3 == o.k3 and t.sign_boundary == o.sign_boundary == 0.3
    assert flown.spec.control.attitude == own.spec.control.attitude
    assert flown.vehicle == own.vehicle and flown.formation is own.formation


def test_every_source_is_a_lockstep_run_of_its_seed_with_its_gains(tmp_path: Path) -> None:
    base = yaml.safe_load((DEPLOY / "rehearsals" / "p1.yaml").read_text())
    for key, sub in (("graph", "graphs/p1.yaml"), ("scenario", "scenarios/p1.yaml"),
                     ("geofence", "geofence.yaml")):  # fmt: skip
        base[key] = str(DEPLOY / sub)
    base["gains"] = str(TUNED)  # a rehearsal file's own gains are overridden by each source's
    paths: dict[str, Path | None] = {"policy:policies": DEPLOY / "policies", "cmaes": TUNED}
    loaded = {src: load_rehearsal(verdict.run_spec(base, 7, src, paths, tmp_path))
              for src in ("constants", "cmaes", "policy:policies")}  # fmt: skip
    assert {r.spec.seed for r in loaded.values()} == {7}
    assert {r.spec.time for r in loaded.values()} == {"lockstep"}
    assert not loaded["constants"].spec.policy and not loaded["cmaes"].spec.policy
    assert (
        loaded["policy:policies"].spec.policy
        and loaded["policy:policies"].policies_path == DEPLOY / "policies"
    )
    assert loaded["cmaes"].gains_path == TUNED and loaded["constants"].gains_path is None
    assert loaded["constants"].spec.gains == "scenario"  # not the app's default
    assert loaded["policy:policies"].gains_path is None
    assert {r.scenario_path for r in loaded.values()} == {DEPLOY / "scenarios" / "p1.yaml"}


def test_paired_differences_their_standard_error_and_the_2se_rule() -> None:
    a = [0.050, 0.052, 0.048, 0.051]
    b = [0.040, 0.043, 0.037, 0.040]  # 10, 9, 11, 11 mm better
    p = verdict.paired(a, b)
    d = np.subtract(b, a)
    assert p["pairs"] == 4 and p["mean_diff_m"] == pytest.approx(d.mean())
    assert p["se_m"] == pytest.approx(d.std(ddof=1) / 2.0)
    assert p["ratio"] == pytest.approx(np.mean(b) / np.mean(a)) and p["beyond_2se"]
    noisy = verdict.paired(a, [0.060, 0.042, 0.058, 0.041])
    assert not noisy["beyond_2se"]
    one = verdict.paired([0.05], [0.04])
    assert one["pairs"] == 1 and math.isnan(one["se_m"]) and not one["beyond_2se"]


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["nowhere.yaml"], "nowhere"),
        (["p1", "--cmaes", "missing.json"], "--cmaes"),
        (["p1", "--policies", "missing-folder"], "--policies"),
        (["p1", "--seeds", "0"], "--seeds"),
    ],
)
def test_bad_input_is_one_line_and_nothing_flies(
    args: list[str], words: str, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    out = tmp_path / "v.json"
    assert verdict.main([*args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err
    assert not out.exists()


def test_a_cmaes_file_that_is_not_one_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"k1": [1, 2], "k2": 1.0}))
    assert verdict.main(["p1", "--cmaes", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "bad.json" in err


def test_results_render_a_saved_verdict_with_its_pairs_and_failures(tmp_path: Path) -> None:
    from flightapp.report.results import end_to_end

    const, tuned = [0.050, 0.052, 0.048], [0.040, 0.043, math.nan]
    runs = [{"seed": s, "source": "constants", "ok": True, "rms_last10s_m": r}
            for s, r in enumerate(const)]  # fmt: skip
    runs += [{"seed": s, "source": "cmaes", "ok": math.isfinite(r), "rms_last10s_m": r}
             for s, r in enumerate(tuned)]  # fmt: skip
    saved = {
        "command": "python -m flightapp.rehearse.verdict p1 --seeds 3",
        "graph": "/x/p1.yaml", "seeds": 3, "duration_s": 20.0, "runs": runs,
        "sources": {"constants": {"flown": 3, "completed": 3, "runs_with_a_drone_lost": 0},
                    "cmaes": {"flown": 3, "completed": 2, "runs_with_a_drone_lost": 1}},
        "cmaes_vs_constants": verdict.paired(const[:2], tuned[:2]),
    }  # fmt: skip
    (tmp_path / "p1.json").write_text(json.dumps(saved).replace("NaN", "null"))
    assert end_to_end(tmp_path / "none") == []
    text = "\n".join(end_to_end(tmp_path))
    assert "### p1: 3 seeds, 20 s of formation" in text and saved["command"] in text
    assert "| `constants` | 3/3 | 0 | 5.00 ± 0.20 | 5.00 | — | — | (the reference) |" in text
    assert "| `cmaes` | 2/3 | 1 | 4.15 ± 0.21 | 4.15 | -0.95 ± 0.05 | 0.81 | **lower** |" in text


def test_a_drone_the_monitor_landed_is_found_in_the_report() -> None:
    """As the rehearsal reported p1 seed 8 with constant gains: drones 2 and 4 braked at the
    floor and landed on lost mocap, 2.25 s into a 20 s formation."""
    report = {
        "formation": {"duration_s": 2.25},
        "per_drone": {
            "1": {"health": {"safety_events": {}}},
            "2": {"health": {"safety_events": {"fence": 1, "mocap_lost": 1}}},
            "4": {"health": {"safety_events": {"fence": 2, "mocap_lost": 1}}},
        },
    }
    assert verdict.safety_of(report) == ({"fence": 3, "mocap_lost": 2}, 2.25)
    events, span = verdict.safety_of({})
    assert events == {} and math.isnan(span)
    # A run whose formation never began (eight drones, 2026-12-25: the verdict died on it
    # after 40 min of flights): no span, and the events still counted.
    events, span = verdict.safety_of(
        {"formation": None, "per_drone": {"3": {"health": {"safety_events": {"fence": 1}}}}}
    )
    assert events == {"fence": 1} and math.isnan(span)


def _flown_by(rehearsal: Any) -> str:
    """The ``flown_by`` a verdict of ``rehearsal`` on its own graph records today."""
    files = [rehearsal.path, rehearsal.scenario_path, rehearsal.geofence_path]
    return verdict.flown_by([*files, rehearsal.graph_path])


def _saved(tmp_path: Path, seeds: int, **over: object) -> Path:
    """A verdict as ``--out`` writes it, with made-up figures, for p1 with three sources."""
    rehearsal = load_rehearsal(DEPLOY / "rehearsals" / "p1.yaml")
    flying = {"constants": "", "cmaes": str(TUNED.resolve()),
              "policy:formation": str((DEPLOY / "policies" / "formation").resolve())}  # fmt: skip
    runs = [{"seed": s, "source": src, "ok": True, "rms_last10s_m": 0.04 + 0.001 * s + 0.002 * k,
             "drone_lost": False}
            for s in range(seeds) for k, src in enumerate(flying)]  # fmt: skip
    saved = {"command": "earlier", "rehearsal": str(rehearsal.path),
             "graph": str(rehearsal.graph_path), "seeds": seeds, "duration_s": 20.0,
             "flown_by": _flown_by(rehearsal), "cpu_kind": cpu_kind(), "source_paths": flying,
             "runs": runs} | over  # fmt: skip
    path = tmp_path / "old.json"
    path.write_text(json.dumps(saved))
    return path


def test_a_verdict_whose_runs_are_all_saved_flies_nothing_and_pairs_policy_with_cmaes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    old = _saved(tmp_path, seeds=3)
    monkeypatch.setattr(verdict, "fly_one", lambda *a: pytest.fail("a saved run was flown"))
    out = tmp_path / "new.json"
    folder = str(DEPLOY / "policies" / "formation")
    args = ["p1", "--seeds", "3", "--cmaes", str(TUNED), "--policies", folder,
            "--reuse", str(old), "--out", str(out)]  # fmt: skip
    assert verdict.main(args) == 0
    capsys.readouterr()
    new = json.loads(out.read_text())
    assert len(new["runs"]) == 9 and all(r["reused_from"] == str(old) for r in new["runs"])
    assert new["cpu_kind"] == cpu_kind()  # what a later --reuse of this one checks
    pair = new["policy:formation_vs_cmaes"]  # 2 mm above the CMA-ES constants on every seed
    assert pair["pairs"] == 3 and pair["mean_diff_m"] == pytest.approx(0.002)
    assert new["cmaes_vs_constants"]["mean_diff_m"] == pytest.approx(0.002)
    assert "cmaes_vs_cmaes" not in new and "constants_vs_cmaes" not in new
    from flightapp.report.results import end_to_end

    (tmp_path / "v").mkdir()
    (tmp_path / "v" / "p1.json").write_text(out.read_text())
    text = "\n".join(end_to_end(tmp_path / "v"))
    assert "- `policy:formation` against `cmaes`: +0.20 ± 0.00 cm over 3 seeds" in text
    from flightapp.report.results import shipped_default

    # every other source against the default, whichever way round the verdict paired them
    ranked = "\n".join(shipped_default(tmp_path / "v", DEPLOY / "policies" / "formation"))
    line = "- p1: `constants` -0.40 ± 0.00 cm over 3 seeds, -0.40 ± 0.00 cm on the 3 whole"
    assert line in ranked
    assert "; `cmaes` -0.20 ± 0.00 cm over 3 seeds, -0.20 ± 0.00 cm on the 3 whole" in ranked
    ranked = "\n".join(shipped_default(tmp_path / "v", None))  # the app flies the constants
    assert "- p1: `cmaes` +0.20 ± 0.00 cm over 3 seeds" in ranked
    assert "`policy:formation` +0.40 ± 0.00 cm over 3 seeds, +0.40 ± 0.00 cm on the 3" in ranked
    ranked = "\n".join(shipped_default(tmp_path / "v", TUNED))  # the app flies CMA-ES's
    assert "- p1: `constants` -0.20 ± 0.00 cm over 3 seeds" in ranked
    assert "; `policy:formation` +0.20 ± 0.00 cm over 3 seeds, +0.20 ± 0.00 cm on" in ranked


def test_only_runs_of_the_same_gains_are_reused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """Another CMA-ES file, or more seeds than were saved, are flown; the rest is taken."""
    old = _saved(tmp_path, seeds=2)
    other = tmp_path / "other_cmaes.json"
    other.write_text(TUNED.read_text())
    flown: list[str] = []

    def fly(spec: Path, *rest: object) -> dict[str, object]:
        flown.append(spec.stem)
        return {"ok": True, "rms_last10s_m": 0.05, "exit_codes": {}, "drone_lost": False}

    monkeypatch.setattr(verdict, "fly_one", fly)
    args = ["p1", "--seeds", "3", "--cmaes", str(other), "--reuse", str(old)]
    assert verdict.main(args) == 0
    new = json.loads(capsys.readouterr().out)
    assert sorted(flown) == ["p1-cmaes-s0", "p1-cmaes-s1", "p1-cmaes-s2", "p1-constants-s2"]
    reused = {(r["seed"], r["source"]) for r in new["runs"] if "reused_from" in r}
    assert reused == {(0, "constants"), (1, "constants")}


def test_the_sources_of_a_verdict_saved_before_it_recorded_them_come_from_its_command() -> None:
    old = {"command": "python -m flightapp.rehearse.verdict p1 --cmaes deploy/x.json "
                      "--policies deploy/policies/formation --jobs 2"}  # fmt: skip
    assert verdict.source_paths(old) == {
        "constants": "",
        "cmaes": str(Path("deploy/x.json").resolve()),
        "policy:formation": str(Path("deploy/policies/formation").resolve()),
    }


@pytest.mark.parametrize(
    ("change", "words"),
    [({"duration_s": 30.0}, "flew another duration"),
     ({"graph": str(DEPLOY / "graphs" / "eight.yaml")}, "flew another graph"),
     ({"runs": "none"}, "is not a saved verdict"),
     ({"flown_by": "0" * 64}, "flew another code or deploy files"),
     ({"flown_by": None}, "flew another code or deploy files"),
     ({"cpu_kind": "riscv64"}, "flew another kind of CPU (cpu_kind riscv64, here"),
     ({"cpu_kind": None}, "flew another kind of CPU (cpu_kind None")],
)  # fmt: skip
def test_a_saved_verdict_of_another_flight_is_refused_in_one_line(
    change: dict[str, object], words: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    monkeypatch.setattr(verdict, "fly_one", lambda *a: pytest.fail("flew after a refusal"))
    old = _saved(tmp_path, seeds=2, **change)
    assert verdict.main(["p1", "--seeds", "2", "--reuse", str(old)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and "Traceback" not in err


def test_the_shipped_default_is_ranked_by_lost_drones_then_rms_over_every_verdict(
    tmp_path: Path,
) -> None:
    """A source is the gains it flew, whatever each verdict called it; one flown in only one
    verdict is not ranked; fewer runs with a lost drone beats a lower RMS."""
    from flightapp.report.results import shipped_default

    policy, other, tuned = tmp_path / "formation", tmp_path / "old", tmp_path / "c.json"

    def saved(name: str, sources: dict[str, tuple[str, int, float]]) -> None:
        v = {"graph": f"/x/{name}.yaml", "command": "",
             "source_paths": {s: str(p) for s, (p, _, _) in sources.items()},
             "sources": {s: {"runs_with_a_drone_lost": n, "rms_mean_m": m}
                         for s, (_, n, m) in sources.items()}}  # fmt: skip
        (tmp_path / "v").mkdir(exist_ok=True)
        (tmp_path / "v" / f"{name}.json").write_text(json.dumps(v))

    saved("p1", {"constants": ("", 1, 0.10), "cmaes": (str(tuned), 0, 0.035),
                 "policy:policy": (str(policy), 0, 0.036),
                 "policy:old": (str(other), 0, 0.01)})  # fmt: skip
    saved("eight", {"constants": ("", 2, 0.37), "cmaes": (str(tuned), 5, 1.1),
                    "policy:formation": (str(policy), 2, 0.42)})  # fmt: skip
    text = "\n".join(shipped_default(tmp_path / "v", policy))
    rows = [line for line in text.splitlines() if line.startswith("| ") and "rank" not in line]
    assert [r.split(" | ")[1] for r in rows] == [
        f"`{policy}`", "the scenario's constant gains", f"`{tuned}`"
    ]  # 2 lost, 3 lost, 5 lost; the old policy flew p1 only
    assert rows[0].endswith("| 2 | 42.00, 3.60 |") and "The default is first" in text
    assert "**The default is not first**" in "\n".join(shipped_default(tmp_path / "v", tuned))
    assert "is not in every verdict" in "\n".join(shipped_default(tmp_path / "v", other))
    constants = "\n".join(shipped_default(tmp_path / "v", None))  # the app flies the constants
    assert "On p1's scenario the flight app flies the scenario's constant gains unless" in constants
    assert "a scenario without a default of its own flies its own constants" in constants
    assert "**The default is not first**: `" in constants
    assert "`APP_POLICIES` in `flightapp/config/paths.py` and `policy: true`" in constants
    assert shipped_default(tmp_path / "none", policy) == []
    # a CMA-ES file first: constant gains, which the app flies by APP_GAINS
    saved("eight", {"constants": ("", 2, 0.37), "cmaes": (str(tuned), 0, 0.30),
                    "policy:formation": (str(policy), 2, 0.42)})  # fmt: skip
    saved("p1", {"constants": ("", 1, 0.10), "cmaes": (str(tuned), 0, 0.035),
                 "policy:policy": (str(policy), 0, 0.036)})  # fmt: skip
    text = "\n".join(shipped_default(tmp_path / "v", None))
    assert f"**The default is not first**: `{tuned}` is." in text
    assert "`APP_GAINS` in `flightapp/config/paths.py`" in text, text
    assert "The default is first" in "\n".join(shipped_default(tmp_path / "v", tuned))


def test_the_shipped_default_pairs_verdicts_by_the_bytes_of_the_gains_not_their_path(
    tmp_path: Path,
) -> None:
    """A CMA-ES file rewritten in place between two verdicts is two sources (it paired the old
    constants' eight-drone figures with the new ones' p1 figures before, 2026-12-25); the
    policy moved to another folder is one, ranked under the path of the app's default."""
    from flightapp.report.results import shipped_default

    policy = DEPLOY / "policies" / "formation"
    digest = gains_digest(policy)
    tuned = str(tmp_path / "c.json")

    def saved(name: str, sources: dict[str, tuple[str, str, int, float]]) -> None:
        v = {"graph": f"/x/{name}.yaml", "command": "",
             "source_paths": {s: p for s, (p, _, _, _) in sources.items()},
             "source_digests": {s: d for s, (_, d, _, _) in sources.items()},
             "sources": {s: {"runs_with_a_drone_lost": n, "rms_mean_m": m}
                         for s, (_, _, n, m) in sources.items()}}  # fmt: skip
        (tmp_path / "v").mkdir(exist_ok=True)
        (tmp_path / "v" / f"{name}.json").write_text(json.dumps(v))

    saved("p1", {"constants": ("", "constants", 1, 0.10), "cmaes": (tuned, "new", 0, 0.035),
                 "policy:moved": ("/elsewhere/moved", digest, 0, 0.036)})  # fmt: skip
    saved("eight", {"constants": ("", "constants", 2, 0.37), "cmaes": (tuned, "old", 0, 0.3),
                    "policy:formation": (str(policy.resolve()), digest, 0, 0.42)})  # fmt: skip
    text = "\n".join(shipped_default(tmp_path / "v", policy))
    rows = [line for line in text.splitlines() if line.startswith("| ") and "rank" not in line]
    assert [r.split(" | ")[1] for r in rows] == [
        f"`{shown(policy.resolve())}`", "the scenario's constant gains"
    ]  # the two CMA-ES contents flew one verdict each: neither is ranked
    assert rows[0].endswith("| 0 | 42.00, 3.60 |")  # eight, then p1: the files' order
    assert "The default is first" in text


def test_runs_are_reused_by_the_bytes_of_their_gains_not_by_where_they_lie(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A verdict with digests: the shipped formation policy copied into another folder keeps
    its runs under its new name; a policy retrained in a folder the saved verdict flew (its
    .npz changed) flies again, as do the constants' seeds that were never saved."""
    import shutil

    shipped = DEPLOY / "policies" / "formation"
    moved, retrained = tmp_path / "moved", tmp_path / "retrained"
    shutil.copytree(shipped, moved)
    shutil.copytree(shipped, retrained)
    flying = {
        "constants": "",
        "policy:formation": str(shipped.resolve()),
        "policy:retrained": str(retrained.resolve()),
    }
    digests = {src: gains_digest(path) for src, path in flying.items()}
    assert digests["policy:retrained"] == digests["policy:formation"] == gains_digest(str(moved))
    rehearsal = load_rehearsal(DEPLOY / "rehearsals" / "p1.yaml")
    runs = [{"seed": s, "source": src, "ok": True, "rms_last10s_m": 0.04, "drone_lost": False}
            for s in range(2) for src in flying]  # fmt: skip
    old = tmp_path / "old.json"
    old.write_text(json.dumps({
        "command": "earlier", "rehearsal": str(rehearsal.path),
        "graph": str(rehearsal.graph_path), "seeds": 2, "duration_s": 20.0,
        "flown_by": _flown_by(rehearsal), "cpu_kind": cpu_kind(), "source_paths": flying,
        "source_digests": digests, "runs": runs,
    }))  # fmt: skip
    npz = retrained / "position.npz"
    npz.write_bytes(npz.read_bytes() + b"\0")  # retrained: other bytes, same folder
    flown: list[str] = []

    def fly(spec: Path, *rest: object) -> dict[str, object]:
        flown.append(spec.stem)
        return {"ok": True, "rms_last10s_m": 0.05, "exit_codes": {}, "drone_lost": False}

    monkeypatch.setattr(verdict, "fly_one", fly)
    args = ["p1", "--seeds", "3", "--policies", str(moved), "--policies", str(retrained),
            "--reuse", str(old)]  # fmt: skip
    assert verdict.main(args) == 0
    new = json.loads(capsys.readouterr().out)
    assert sorted(flown) == [
        "p1-constants-s2", "p1-policy-moved-s2",
        "p1-policy-retrained-s0", "p1-policy-retrained-s1", "p1-policy-retrained-s2",
    ]  # fmt: skip
    reused = {(r["seed"], r["source"]) for r in new["runs"] if "reused_from" in r}
    assert reused == {(0, "constants"), (1, "constants"), (0, "policy:moved"), (1, "policy:moved")}
    assert new["source_digests"]["policy:moved"] == digests["policy:formation"]
    assert new["source_digests"]["policy:retrained"] != digests["policy:retrained"]


def test_a_policy_folder_without_its_files_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(verdict, "fly_one", lambda *a: pytest.fail("flew a policy it cannot read"))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert verdict.main(["p1", "--seeds", "1", "--policies", str(empty)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "position.json" in err and "Traceback" not in err


def test_flown_by_changes_with_the_code_and_deploy_files_but_not_the_policies(
    tmp_path: Path,
) -> None:
    """A run is a function of the code and deploy files too: edit either and a saved verdict
    no longer matches; a policy's own files are its source digest's business."""
    for pkg in verdict.FLOWN_PACKAGES:
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "a.py").write_text("x = 1\n")
    (tmp_path / "deploy" / "policies").mkdir(parents=True)
    (tmp_path / "deploy" / "graphs").mkdir()
    (tmp_path / "deploy" / "graphs" / "p1.yaml").write_text("name: p1\n")
    (tmp_path / "deploy" / "policies" / "p.yaml").write_text("a: 1\n")
    own = tmp_path / "mine.yaml"
    own.write_text("seed: 0\n")
    before = verdict.flown_by([own], root=tmp_path)
    (tmp_path / "deploy" / "policies" / "p.yaml").write_text("a: 2\n")
    assert verdict.flown_by([own], root=tmp_path) == before
    for changed in (tmp_path / "mock_px4" / "a.py", tmp_path / "deploy" / "graphs" / "p1.yaml",
                    own):  # fmt: skip
        old = changed.read_text()
        changed.write_text(old + "# edited\n")
        assert verdict.flown_by([own], root=tmp_path) != before, changed
        changed.write_text(old)
    assert verdict.flown_by([own], root=tmp_path) == before
    import shutil  # the same files in a clone elsewhere: the same digest

    clone = tmp_path.parent / f"{tmp_path.name}-clone"
    shutil.copytree(tmp_path, clone)
    assert verdict.flown_by([clone / "mine.yaml"], root=clone) == before
