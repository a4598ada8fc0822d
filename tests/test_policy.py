"""Exported gain policy (docs/equations.md §10): torch export → numpy runtime equivalence, the gain
floor under any input, NaN fallback, malformed files, and the GainSource contract."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flightapp.config.policy_file import (
    PolicyFormatError,
    load_policy,
    policy_from_parts,
    policy_paths,
)
from flightapp.config.policy_file import save_policy as save
from flightapp.control.fntsmc import (
    SmcExponents,
    SmcGains,
    TranslationalTerms,
    translational_fntsmc,
)
from flightapp.control.gain_contract import GAIN_ORDER
from flightapp.control.policy import GainPolicy, PolicyGainSource

HAS_TORCH = importlib.util.find_spec("torch") is not None
needs_torch = pytest.mark.skipif(not HAS_TORCH, reason="the exporter needs torch (trainer)")
if HAS_TORCH:
    import torch
    from torch import nn

    from flightapp.train.export import ExportError, export_actor, torch_gains

EPS = 0.01
FALLBACK = np.array([2.0, 2.0, 2.5, 1.0, 1.0, 1.2, 3.0, 3.0, 3.5])


def make_actor(seed: int, dtype: str = "float32", hidden: tuple[int, ...] = (64, 64, 32)) -> Any:
    """6 → hidden → 9 with alternating Tanh / ReLU hidden activations, linear output."""
    torch.manual_seed(seed)
    layers: list[Any] = []
    sizes = (6, *hidden, 9)
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.Tanh() if i % 2 == 0 else nn.ReLU())
    return nn.Sequential(*layers).to(getattr(torch, dtype))


def normaliser(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    return rng.normal(0.0, 0.5, 6), rng.uniform(0.0, 4.0, 6)


def export(tmp_path: Path, actor: Any, mean: Any, var: Any, clip: float = 5.0) -> GainPolicy:
    export_actor(
        actor,
        mean,
        var,
        tmp_path / "pos_policy",
        loop="position",
        eps=EPS,
        fallback_gains=FALLBACK,
        clip_obs=clip,
        training_info={"config": "train.yaml", "seed": 3, "episodes": 6000},
    )
    return load_policy(tmp_path / "pos_policy")


def random_policy(
    tmp_path: Path, seed: int, sizes: tuple[int, ...] = (6, 64, 64, 32, 9)
) -> GainPolicy:
    """A policy written by the numpy-only :func:`save` (no torch needed)."""
    rng = np.random.default_rng(seed)
    n = len(sizes) - 1
    stem = tmp_path / f"random_{seed}"
    save(
        stem,
        [rng.normal(0.0, 1.0 / np.sqrt(sizes[i]), (sizes[i + 1], sizes[i])) for i in range(n)],
        [rng.normal(0.0, 0.5, sizes[i + 1]) for i in range(n)],
        ["tanh"] * (n - 1) + ["linear"],
        loop="position",
        obs_mean=rng.normal(0.0, 0.5, 6),
        obs_var=rng.uniform(0.1, 2.0, 6),
        clip_obs=10.0,
        gain_floor_eps=EPS,
        fallback_gains=FALLBACK,
    )
    return load_policy(stem)


# --------------------------------------------------------------------------- equivalence


@needs_torch
@pytest.mark.parametrize("dtype", ["float32", "float64"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_numpy_runtime_matches_torch(tmp_path: Path, dtype: str, seed: int) -> None:
    rng = np.random.default_rng(seed)
    actor = make_actor(seed, dtype)
    mean, var = normaliser(rng)
    pol = export(tmp_path, actor, mean, var)
    obs = rng.normal(0.0, 3.0, (500, 6))
    expected = torch_gains(actor, mean, var, 5.0, EPS, obs)
    np.testing.assert_allclose(pol.gains(obs), expected, rtol=0, atol=1e-6)
    raw = pol.evaluate_raw(obs)
    np.testing.assert_allclose(np.maximum(raw, 0.0) + EPS, expected, rtol=0, atol=1e-6)
    assert pol.nan_fallbacks == 0


@needs_torch
def test_wrapped_actor_and_torch_normaliser_tensors(tmp_path: Path) -> None:
    class WrappedActor(nn.Module):
        def __init__(self, net: Any) -> None:
            super().__init__()
            self.net = net
            self.log_std = nn.Parameter(torch.zeros(9))

    actor = WrappedActor(make_actor(7, hidden=(16,)))
    mean, var = torch.linspace(-1.0, 1.0, 6), torch.full((6,), 0.25)
    pol = export(tmp_path, actor, mean, var)
    assert pol.layer_sizes == (6, 16, 9)
    assert pol.activations == ("tanh", "linear")
    obs = np.random.default_rng(7).normal(size=(50, 6))
    np.testing.assert_allclose(
        pol.gains(obs), torch_gains(actor, mean, var, 5.0, EPS, obs), rtol=0, atol=1e-6
    )


@needs_torch
def test_header_records_provenance(tmp_path: Path) -> None:
    export(tmp_path, make_actor(0), np.zeros(6), np.ones(6))
    header = json.loads((tmp_path / "pos_policy.json").read_text())
    assert header["format_version"] == 1
    assert header["loop"] == "position"
    assert header["layer_sizes"] == [6, 64, 64, 32, 9]
    assert header["gain_order"] == list(GAIN_ORDER)
    assert header["training"]["episodes"] == 6000
    assert header["created_utc"].endswith("+00:00")
    for name in ("pos_policy.json", "pos_policy.npz", "pos_policy"):
        assert load_policy(tmp_path / name).loop == "position"


@needs_torch
def test_exporter_rejects_unsupported_layers(tmp_path: Path) -> None:
    with pytest.raises(ExportError, match="Dropout"):
        export_actor(
            nn.Sequential(nn.Linear(6, 9), nn.Dropout()),
            np.zeros(6),
            np.ones(6),
            tmp_path / "p",
            "position",
            EPS,
            FALLBACK,
        )
    with pytest.raises(PolicyFormatError, match="8 outputs"):
        export_actor(
            nn.Sequential(nn.Linear(6, 8)),
            np.zeros(6),
            np.ones(6),
            tmp_path / "p",
            "position",
            EPS,
            FALLBACK,
        )
    assert not policy_paths(tmp_path / "p")[0].exists()


# --------------------------------------------------------------------------- properties


def hostile_inputs(rng: np.random.Generator, n: int) -> np.ndarray:
    specials = np.array([np.inf, -np.inf, 1e308, -1e308, 1e30, 0.0, -0.0, 1e-300])
    obs = rng.normal(0.0, 10.0, (n, 6))
    mask = rng.random((n, 6)) < 0.4
    obs[mask] = rng.choice(specials, int(mask.sum()))
    obs[0] = 0.0
    obs[1] = np.inf
    obs[2] = -np.inf
    return obs


@pytest.mark.parametrize("scale", [0.1, 1.0, 100.0, 1e6, 1e150])
def test_gains_finite_and_floored_for_any_weights_and_inputs(scale: float) -> None:
    rng = np.random.default_rng(int(np.log10(scale) + 10))
    sizes = [6, 32, 32, 9]
    for acts in (["tanh", "tanh", "linear"], ["relu", "relu", "linear"], ["linear"] * 3):
        arrays = {}
        for i in range(3):
            arrays[f"w{i}"] = rng.normal(0.0, scale, (sizes[i + 1], sizes[i]))
            arrays[f"b{i}"] = rng.normal(0.0, scale, sizes[i + 1])
        pol = policy_from_parts(header(layer_sizes=sizes, activations=acts), arrays)
        g = pol.gains(hostile_inputs(rng, 400))
        assert g.shape == (400, 9)
        assert np.all(np.isfinite(g))
        assert np.all(g >= EPS)
        assert pol.nan_fallbacks == 0


def test_nan_rows_get_fallback_and_are_counted(tmp_path: Path) -> None:
    pol = random_policy(tmp_path, 4)
    rng = np.random.default_rng(4)
    obs = rng.normal(size=(20, 6))
    clean = pol.gains(obs)
    nan_rows = [3, 7, 8]
    obs[3, 0] = np.nan
    obs[7] = np.nan
    obs[8, 5] = np.nan
    obs[9, 2] = np.inf  # inf alone is not a fallback case
    g = pol.gains(obs)
    assert pol.nan_fallbacks == 3
    np.testing.assert_array_equal(g[nan_rows], np.tile(FALLBACK, (3, 1)))
    others = [i for i in range(20) if i not in nan_rows and i != 9]
    np.testing.assert_array_equal(g[others], clean[others])
    assert np.all(np.isfinite(g[9])) and np.all(g[9] >= EPS)
    pol.gains(obs[:4])
    assert pol.nan_fallbacks == 4


def test_one_row_and_empty_batch(tmp_path: Path) -> None:
    pol = random_policy(tmp_path, 5)
    assert pol.gains(np.zeros((1, 6))).shape == (1, 9)
    assert pol.gains(np.zeros(6)).shape == (1, 9)
    assert pol.gains(np.zeros((0, 6))).shape == (0, 9)
    with pytest.raises(ValueError, match=r"\(R, 6\)"):
        pol.gains(np.zeros((2, 5)))


def test_policy_module_does_not_import_torch() -> None:
    code = (
        "import sys, flightapp.control.policy, flightapp.config.policy_file, "
        "flightapp.control.loops; "
        "sys.exit(1 if 'torch' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code], check=False).returncode == 0


# --------------------------------------------------------------------------- GainSource


def test_policy_gain_source_in_translational_law(tmp_path: Path) -> None:
    pol = random_policy(tmp_path, 6)
    base = SmcGains.of(2.0, 1.0, np.array([0.3, 0.4, 0.5]), 3.0, sign_boundary=0.07)
    src = PolicyGainSource(pol, base)
    rng = np.random.default_rng(6)
    n = 4
    e, e_dot = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    gains = src.gains(e, e_dot)
    for k in (gains.k1, gains.k2, gains.k3, gains.k4):
        assert k.shape == (n, 3)
    np.testing.assert_array_equal(gains.k3, np.tile([0.3, 0.4, 0.5], (n, 1)))
    assert gains.sign_boundary == 0.07
    g = pol.gains(np.concatenate([e, e_dot], axis=1))
    np.testing.assert_array_equal(gains.k1, g[:, 0:3])
    np.testing.assert_array_equal(gains.k2, g[:, 3:6])
    np.testing.assert_array_equal(gains.k4, g[:, 6:9])
    np.testing.assert_array_equal(src.last_gains, g)
    # The law accepts per-drone, per-axis gains and matches a row-by-row evaluation.
    terms = TranslationalTerms(np.full(n, 2.0), rng.normal(size=(n, 3)), e_dot, 0.1)
    z = np.zeros((n, 3))
    u, _ = translational_fntsmc(e, e_dot, terms, z, z, gains, SmcExponents())
    for i in range(n):
        gi = SmcGains(gains.k1[i], gains.k2[i], gains.k3[i], gains.k4[i], 0.07)
        ti = TranslationalTerms(
            terms.gain[i : i + 1], terms.lambda0[i : i + 1], e_dot[i : i + 1], 0.1
        )
        ui, _ = translational_fntsmc(
            e[i : i + 1], e_dot[i : i + 1], ti, z[:1], z[:1], gi, SmcExponents()
        )
        np.testing.assert_allclose(u[i], ui[0], rtol=1e-12)


def test_policy_gain_source_adapting_k4_only(tmp_path: Path) -> None:
    pol = random_policy(tmp_path, 8)
    base = SmcGains.of(2.0, 1.0, 0.3, 3.0)
    src = PolicyGainSource(pol, base, adapted=("k4",))
    e = np.ones((2, 3))
    gains = src.gains(e, -e)
    np.testing.assert_array_equal(gains.k1, np.full((2, 3), 2.0))
    np.testing.assert_array_equal(gains.k2, np.full((2, 3), 1.0))
    np.testing.assert_array_equal(gains.k4, pol.gains(np.hstack([e, -e]))[:, 6:9])
    one = src.gains(np.ones(3), np.zeros(3))
    assert one.k4.shape == (3,) and one.k3.shape == (3,)
    with pytest.raises(ValueError, match="subset"):
        PolicyGainSource(pol, base, adapted=("k3",))


# --------------------------------------------------------------------------- malformed files


def header(**changes: Any) -> dict[str, Any]:
    h: dict[str, Any] = {
        "format_version": 1,
        "loop": "attitude",
        "layer_sizes": [6, 8, 9],
        "activations": ["tanh", "linear"],
        "obs_mean": [0.0] * 6,
        "obs_var": [1.0] * 6,
        "clip_obs": 10.0,
        "gain_floor_eps": EPS,
        "gain_order": list(GAIN_ORDER),
        "fallback_gains": FALLBACK.tolist(),
        "training": {},
        "code_version": "0.1.0",
        "created_utc": "2025-01-01T00:00:00+00:00",
    }
    h.update(changes)
    return h


def write_small(tmp_path: Path) -> Path:
    rng = np.random.default_rng(0)
    stem = tmp_path / "att"
    save(
        stem,
        [rng.normal(size=(8, 6)), rng.normal(size=(9, 8))],
        [rng.normal(size=8), rng.normal(size=9)],
        ["tanh", "linear"],
        loop="attitude",
        obs_mean=np.zeros(6),
        obs_var=np.ones(6),
        clip_obs=10.0,
        gain_floor_eps=EPS,
        fallback_gains=FALLBACK,
    )
    return stem


def edit_header(stem: Path, **changes: Any) -> None:
    p = Path(f"{stem}.json")
    h = json.loads(p.read_text())
    h.update(changes)
    for key, value in changes.items():
        if value is DROP:
            del h[key]
    p.write_text(json.dumps(h))


def edit_arrays(stem: Path, **changes: Any) -> None:
    p = Path(f"{stem}.npz")
    with np.load(p) as d:
        arrays = dict(d)
    arrays.update(changes)
    np.savez(p, **{k: v for k, v in arrays.items() if v is not DROP})


DROP = object()


def _truncate(stem: Path) -> None:
    p = Path(f"{stem}.npz")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])


def _bad_json(stem: Path) -> None:
    Path(f"{stem}.json").write_text('{"format_version": 1,\n "loop": ')


MALFORMED: dict[str, tuple[Any, str, str]] = {
    "missing json": (lambda s: Path(f"{s}.json").unlink(), "json", "not found"),
    "missing npz": (lambda s: Path(f"{s}.npz").unlink(), "npz", "not found"),
    "bad json": (_bad_json, "json", "invalid JSON"),
    "not an object": (lambda s: Path(f"{s}.json").write_text("[1, 2]"), "json", "object"),
    "truncated npz": (_truncate, "npz", "cannot read weights"),
    "npz is text": (lambda s: Path(f"{s}.npz").write_text("hello"), "npz", "cannot read"),
    "wrong weight shape": (
        lambda s: edit_arrays(s, w1=np.zeros((9, 7))),
        "npz",
        r"w1: shape \(9, 7\)",
    ),
    "wrong bias shape": (lambda s: edit_arrays(s, b0=np.zeros(7)), "npz", "b0: shape"),
    "missing array": (lambda s: edit_arrays(s, b1=DROP), "npz", r"missing \['b1'\]"),
    "extra array": (lambda s: edit_arrays(s, w2=np.zeros((9, 9))), "npz", "unexpected"),
    "nan weight": (
        lambda s: edit_arrays(s, w0=np.full((8, 6), np.nan)),
        "npz",
        "w0: values must be finite",
    ),
    "inf bias": (lambda s: edit_arrays(s, b1=np.full(9, np.inf)), "npz", "finite"),
    "string weights": (lambda s: edit_arrays(s, w0=np.full((8, 6), "a")), "npz", "dtype"),
    "sizes disagree with arrays": (
        lambda s: edit_header(s, layer_sizes=[6, 7, 9]),
        "npz",
        "w0: shape",
    ),
    "unknown activation": (
        lambda s: edit_header(s, activations=["tanh", "gelu"]),
        "json",
        "unknown 'gelu'",
    ),
    "activation count": (lambda s: edit_header(s, activations=["tanh"]), "json", "one per"),
    "eps zero": (lambda s: edit_header(s, gain_floor_eps=0.0), "json", "gain_floor_eps"),
    "eps negative": (lambda s: edit_header(s, gain_floor_eps=-1.0), "json", "gain_floor_eps"),
    "eps nan": (lambda s: edit_header(s, gain_floor_eps=float("nan")), "json", "gain_floor"),
    "eps string": (lambda s: edit_header(s, gain_floor_eps="0.1"), "json", "gain_floor_eps"),
    "format version 2": (lambda s: edit_header(s, format_version=2), "json", "format_version"),
    "format version bool": (
        lambda s: edit_header(s, format_version=True),
        "json",
        "format_version",
    ),
    "8 outputs": (lambda s: edit_header(s, layer_sizes=[6, 8, 8]), "json", "8 outputs"),
    "5 inputs": (lambda s: edit_header(s, layer_sizes=[5, 8, 9]), "json", "5 inputs"),
    "bad loop": (lambda s: edit_header(s, loop="yaw"), "json", "loop"),
    "negative var": (lambda s: edit_header(s, obs_var=[1, 1, -1, 1, 1, 1]), "json", "obs_var"),
    "short mean": (lambda s: edit_header(s, obs_mean=[0.0] * 5), "json", "obs_mean"),
    "clip zero": (lambda s: edit_header(s, clip_obs=0), "json", "clip_obs"),
    "fallback nan": (
        lambda s: edit_header(s, fallback_gains=[float("nan")] * 9),
        "json",
        "fallback_gains",
    ),
    "fallback zero": (lambda s: edit_header(s, fallback_gains=[0.0] * 9), "json", "fallback"),
    "fallback length": (lambda s: edit_header(s, fallback_gains=[1.0] * 8), "json", "fallback"),
    "gain order": (
        lambda s: edit_header(s, gain_order=list(reversed(GAIN_ORDER))),
        "json",
        "gain_order",
    ),
    "missing key": (lambda s: edit_header(s, obs_var=DROP), "json", "missing keys"),
    "unknown key": (lambda s: edit_header(s, notes="x"), "json", "unknown keys"),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_files_raise_one_line_error(tmp_path: Path, case: str) -> None:
    stem = write_small(tmp_path)
    load_policy(stem)  # valid before the damage
    damage, which, pattern = MALFORMED[case]
    damage(stem)
    with pytest.raises(PolicyFormatError, match=pattern) as info:
        load_policy(stem)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"{stem}.{which}: ")
    assert isinstance(info.value, ValueError)


def test_wrong_loop_is_rejected(tmp_path: Path) -> None:
    stem = write_small(tmp_path)
    with pytest.raises(PolicyFormatError, match="loop is 'attitude', expected 'position'"):
        load_policy(stem, loop="position")


def test_save_refuses_invalid_policy(tmp_path: Path) -> None:
    with pytest.raises(PolicyFormatError, match="gain_floor_eps"):
        save(
            tmp_path / "bad",
            [np.zeros((9, 6))],
            [np.zeros(9)],
            ["linear"],
            loop="position",
            obs_mean=np.zeros(6),
            obs_var=np.ones(6),
            clip_obs=10.0,
            gain_floor_eps=0.0,
            fallback_gains=FALLBACK,
        )
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("adapted", [("k1", "k2", "k4"), ("k4",)])
def test_one_drones_gains_are_its_row_of_the_batch(
    tmp_path: Path, adapted: tuple[str, ...]
) -> None:
    """The flight app asks for one drone (1-D ``e``, ``ė``): the same gains as that drone's
    row of a batched call (to rounding: BLAS may sum a (1, 6) product in another order than
    a (3, 6) one), as (3,) vectors, the log's (1, 9) row, the base for the rest."""
    pol = random_policy(tmp_path, 6)
    base = SmcGains.of(2.0, 1.0, np.array([0.3, 0.4, 0.5]), 3.0)
    rng = np.random.default_rng(8)
    e, e_dot = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    batch = PolicyGainSource(pol, base, adapted)
    src = PolicyGainSource(pol, base, adapted)
    every = batch.gains(e, e_dot)
    one = src.gains(e[1], e_dot[1])
    for name in ("k1", "k2", "k3", "k4"):
        got, want = getattr(one, name), getattr(every, name)[1]
        assert got.shape == (3,)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=0.0)
        if name not in adapted:
            np.testing.assert_array_equal(got, getattr(base, name))
    assert src.last_gains.shape == (1, 9)
    np.testing.assert_allclose(src.last_gains[0], batch.last_gains[1], rtol=1e-12, atol=0.0)
