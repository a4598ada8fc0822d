"""Gain policy files: the validating reader and the writer (docs/equations.md §10).

A policy is two files that share a stem: ``<stem>.json`` (header) and ``<stem>.npz``
(weights). Only numpy reads them; the trainer writes them through :func:`save_policy` (see
:mod:`flightapp.train.export`), so the flight app never imports torch. What the numbers
mean (gain layout, ``ReLU(a) + ε`` and its NaN rule, the observation ``[e, ė]`` and its
normalisation) is :mod:`flightapp.control.gain_contract`; the runtime that evaluates a
loaded policy is :class:`flightapp.control.policy.GainPolicy`.

Header ``<stem>.json`` (an object; every key required, no others allowed):
    ``format_version``  int, 1 (this module reads exactly :data:`FORMAT_VERSION`).
    ``loop``            ``"position"`` or ``"attitude"``: the loop the policy was trained for.
    ``layer_sizes``     ints ``[6, h_1, …, 9]``: input, hidden and output widths.
    ``activations``     one per layer (``len(layer_sizes) − 1``), each ``"tanh"``, ``"relu"``
                        or ``"linear"``; usually ``["tanh", …, "tanh", "linear"]``.
    ``obs_mean``        6 floats, the running observation mean saved with the weights.
    ``obs_var``         6 floats ``>= 0``, the running observation variance.
    ``clip_obs``        float ``> 0``: bound of the normalised observation.
    ``gain_floor_eps``  float ``> 0``: ε of ``ReLU(a) + ε``.
    ``gain_order``      exactly :data:`~flightapp.control.gain_contract.GAIN_ORDER`
                        (``"k1_x", …, "k4_z"``), a guard against a reordered action vector.
    ``fallback_gains``  9 floats ``>= gain_floor_eps`` in ``gain_order``: used for NaN rows.
    ``training``        free object (config, seed, episodes, …) for provenance.
    ``code_version``    string, the ``flightapp`` version that wrote the file.
    ``created_utc``     string, ISO 8601 UTC time of the export.

Weights ``<stem>.npz`` (``np.savez``, no pickles): for layer ``i = 0 … L−1`` the arrays
``w{i}`` of shape ``(layer_sizes[i+1], layer_sizes[i])`` (the ``torch.nn.Linear`` layout,
so a layer is ``x @ w.T + b``) and ``b{i}`` of shape ``(layer_sizes[i+1],)``; no other
arrays. All values finite.

Every problem with either file raises :class:`PolicyFormatError`, one line naming the file.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import re
import zlib
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final
from zipfile import BadZipFile, ZipFile

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp import __version__
from flightapp.control.gain_contract import ACT_DIM, GAIN_ORDER, OBS_DIM
from flightapp.control.policy import ACTIVATIONS, LOOPS, GainPolicy

Array = NDArray[np.float64]

FORMAT_VERSION: Final = 1
_HEADER_KEYS: Final = frozenset(
    {
        "format_version",
        "loop",
        "layer_sizes",
        "activations",
        "obs_mean",
        "obs_var",
        "clip_obs",
        "gain_floor_eps",
        "gain_order",
        "fallback_gains",
        "training",
        "code_version",
        "created_utc",
    }
)


class PolicyFormatError(ValueError):
    """A policy file is missing or invalid; ``str(err)`` is ``"<file>: <what is wrong>"``."""

    def __init__(self, path: Path | str, problem: str) -> None:
        self.path = _one_line(str(path))
        self.problem = _one_line(problem)
        super().__init__(f"{self.path}: {self.problem}")


def _one_line(text: str) -> str:
    return text.replace("\r", "\\r").replace("\n", "\\n")


def policy_paths(path: Path | str) -> tuple[Path, Path]:
    """``(json, npz)`` paths of a policy given either file or the bare stem."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".json", ".npz") else p
    return Path(f"{stem}.json"), Path(f"{stem}.npz")


def gains_digest(path: Path | str) -> str:
    """The gains a file or folder holds, as a SHA-256: of a CMA-ES result file, or of a policy
    folder's ``position.json`` and ``position.npz``; ``"constants"`` for ``""`` (a scenario's
    own gains). Two sources with the same digest fly the same gains, whatever their paths."""
    if not str(path):
        return "constants"
    where = Path(path)
    digest = hashlib.sha256()
    for f in [where] if where.is_file() else [where / "position.json", where / "position.npz"]:
        digest.update(f.name.encode() + b"\0" + f.read_bytes())
    return digest.hexdigest()


def load_policy(path: Path | str, loop: str | None = None) -> GainPolicy:
    """Read and validate ``<stem>.json`` + ``<stem>.npz``; ``path`` is either or the stem.

    With ``loop`` given, a policy trained for the other loop is rejected.
    """
    json_path, npz_path = policy_paths(path)
    header = _read_header(json_path)
    sizes = _check_header(header, json_path)["layer_sizes"]
    arrays = _read_arrays(npz_path, expected_shapes(sizes))
    policy = policy_from_parts(header, arrays, json_path, npz_path)
    if loop is not None and policy.loop != loop:
        raise PolicyFormatError(json_path, f"loop is {policy.loop!r}, expected {loop!r}")
    return policy


def policy_from_parts(
    header: Mapping[str, Any],
    arrays: Mapping[str, Array],
    json_path: Path | str = "<header>",
    npz_path: Path | str = "<weights>",
) -> GainPolicy:
    """Validate an in-memory header and weight set (the paths only label errors)."""
    h = _check_header(header, json_path)
    sizes: list[int] = h["layer_sizes"]
    weights, biases = _check_arrays(arrays, sizes, npz_path)
    return GainPolicy(
        weights=weights,
        biases=biases,
        activations=tuple(h["activations"]),
        obs_mean=h["obs_mean"],
        obs_var=h["obs_var"],
        clip_obs=h["clip_obs"],
        eps=h["gain_floor_eps"],
        fallback_gains=h["fallback_gains"],
        loop=h["loop"],
        header=dict(header),
    )


# --------------------------------------------------------------------------- reading files


# Bounds of what a policy file may claim, checked before anything is allocated: the
# shipped policies are 3 kB of header and 7 065 parameters ([6, 64, 64, 32, 9]); an MLP
# evaluated every 10 ms on a companion computer's CPU stays far below these.
MAX_HEADER_BYTES: Final = 1 << 20  # 1 MiB of JSON
MAX_JSON_DEPTH: Final = 64  # nested objects and arrays
MAX_LAYERS: Final = 32
MAX_WIDTH: Final = 4096  # units in one layer
MAX_PARAMETERS: Final = 1 << 22  # weights + biases, 32 MiB as float64
MAX_NPZ_BYTES: Final = 64 << 20

_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKET = re.compile(r"[\[\]{}]")


def json_depth(text: str, limit: int) -> int:
    """Nesting depth of JSON ``text`` (strings skipped), counting no further than
    ``limit + 1``: a linear scan, so that a deep document is refused before ``json`` recurses."""
    depth = deepest = 0
    for m in _BRACKET.finditer(_STRING.sub('""', text)):
        depth += 1 if m.group() in "[{" else -1
        if depth > deepest:
            deepest = depth
            if deepest > limit:
                break
    return deepest


def parse_json(text: str, max_depth: int = MAX_JSON_DEPTH) -> Any:
    """``json.loads`` of a document nested at most ``max_depth`` deep; ``ValueError`` (one
    line) for a deeper one, bad syntax or a number Python will not convert."""
    if json_depth(text, max_depth) > max_depth:
        raise ValueError(f"nested deeper than {max_depth} levels")
    try:
        return json.loads(text)
    except json.JSONDecodeError as err:
        raise ValueError(str(err)) from None
    except (ValueError, RecursionError) as err:  # e.g. an int of more than 4300 digits
        raise ValueError(str(err).split("\n", 1)[0]) from None


def _read_header(json_path: Path) -> Any:
    try:
        with json_path.open("rb") as f:
            raw = f.read(MAX_HEADER_BYTES + 1)
    except FileNotFoundError:
        raise PolicyFormatError(json_path, "header file not found") from None
    except OSError as err:
        raise PolicyFormatError(json_path, f"cannot read header: {err}") from None
    if len(raw) > MAX_HEADER_BYTES:
        raise PolicyFormatError(json_path, f"header is larger than {MAX_HEADER_BYTES} bytes")
    try:
        return parse_json(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise PolicyFormatError(json_path, "cannot read header: not UTF-8 text") from None
    except ValueError as err:
        raise PolicyFormatError(json_path, f"invalid JSON: {err}") from None


def expected_shapes(sizes: Sequence[int]) -> dict[str, tuple[int, ...]]:
    """The arrays ``layer_sizes`` needs: ``w{i}`` (out, in) and ``b{i}`` (out,)."""
    out: dict[str, tuple[int, ...]] = {}
    for i in range(len(sizes) - 1):
        out[f"w{i}"] = (sizes[i + 1], sizes[i])
        out[f"b{i}"] = (sizes[i + 1],)
    return out


def _npy_header(zf: ZipFile, member: str) -> tuple[tuple[int, ...], np.dtype[Any]]:
    """Shape and dtype an .npz member claims, read from its .npy header alone."""
    with zf.open(member) as f:
        version = np.lib.format.read_magic(f)
        if version == (1, 0):
            shape, _, dtype = np.lib.format.read_array_header_1_0(f)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = np.lib.format.read_array_header_2_0(f)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    return tuple(shape), dtype


def _check_npz_headers(npz_path: Path, expected: Mapping[str, tuple[int, ...]] | None) -> None:
    """Before any array is read: the archive holds exactly the arrays ``expected``, each
    with that shape and a plain numeric dtype (or, without ``expected``, at most
    :data:`MAX_PARAMETERS` values in all)."""
    if npz_path.stat().st_size > MAX_NPZ_BYTES:
        raise PolicyFormatError(npz_path, f"weights file is larger than {MAX_NPZ_BYTES} bytes")
    with ZipFile(npz_path) as zf:
        members = zf.namelist()
        if len(members) > 2 * MAX_LAYERS or not all(n.endswith(".npy") for n in members):
            raise PolicyFormatError(npz_path, "not an .npz of at most 64 .npy arrays")
        names = {n[: -len(".npy")] for n in members}
        if expected is not None and names != set(expected):
            missing, extra = sorted(set(expected) - names), sorted(names - set(expected))
            raise PolicyFormatError(
                npz_path,
                f"arrays must be {sorted(expected)} (missing {missing}, unexpected {extra})",
            )
        total = 0
        for member in members:
            name = member[: -len(".npy")]
            shape, dtype = _npy_header(zf, member)
            if dtype.kind not in "fiu" or dtype.itemsize > 8 or dtype.hasobject:
                raise PolicyFormatError(npz_path, f"{name}: dtype {dtype} is not numeric")
            if expected is not None and shape != expected[name]:
                raise PolicyFormatError(
                    npz_path, f"{name}: shape {shape} (from its header), layer_sizes need "
                    f"{expected[name]}"
                )  # fmt: skip
            total += math.prod(shape)
            if total > MAX_PARAMETERS:
                raise PolicyFormatError(
                    npz_path, f"arrays claim more than {MAX_PARAMETERS} values in all"
                )


def _read_arrays(
    npz_path: Path, expected: Mapping[str, tuple[int, ...]] | None = None
) -> dict[str, Array]:
    if not npz_path.is_file():
        raise PolicyFormatError(npz_path, "weights file not found")
    try:
        _check_npz_headers(npz_path, expected)
        # Opened here, not by np.load: np.load leaks its handle when the zip is corrupt.
        with npz_path.open("rb") as f:
            data = np.load(f, allow_pickle=False)
            if not isinstance(data, np.lib.npyio.NpzFile):
                raise PolicyFormatError(npz_path, "not an .npz archive (a single .npy array?)")
            with data:
                return {name: np.asarray(data[name]) for name in data.files}
    except (BadZipFile, OSError, EOFError, KeyError, ValueError, zlib.error) as err:
        if isinstance(err, PolicyFormatError):
            raise
        problem = str(err).split("\n", 1)[0]
        raise PolicyFormatError(npz_path, f"cannot read weights: {problem}") from None


# --------------------------------------------------------------------------- validation


def _check_header(header: Any, path: Path | str) -> dict[str, Any]:
    """Return the header's values converted (floats, float64 arrays), or raise."""

    def fail(problem: str) -> PolicyFormatError:
        return PolicyFormatError(path, problem)

    if not isinstance(header, dict):
        raise fail(f"header must be a JSON object, got {type(header).__name__}")
    version = header.get("format_version")
    if type(version) is not int or version != FORMAT_VERSION:
        raise fail(
            f"format_version: unsupported {version!r}, this reader supports {FORMAT_VERSION}"
        )
    missing = sorted(_HEADER_KEYS - header.keys())
    if missing:
        raise fail(f"missing keys {missing}")
    unknown = sorted(set(header) - _HEADER_KEYS)
    if unknown:
        raise fail(f"unknown keys {unknown}")
    if header["loop"] not in LOOPS:
        raise fail(f"loop: must be one of {list(LOOPS)}, got {header['loop']!r}")
    sizes = _check_sizes(header["layer_sizes"], fail)
    acts = header["activations"]
    if not isinstance(acts, list) or len(acts) != len(sizes) - 1:
        raise fail(f"activations: need a list of {len(sizes) - 1} names (one per layer)")
    for i, act in enumerate(acts):
        if act not in ACTIVATIONS:
            raise fail(f"activations[{i}]: unknown {act!r}, known {list(ACTIVATIONS)}")
    if header["gain_order"] != list(GAIN_ORDER):
        raise fail(f"gain_order: must be {list(GAIN_ORDER)}, got {header['gain_order']!r}")
    eps = _positive_float(header["gain_floor_eps"], "gain_floor_eps", fail)
    fallback = _float_vector(header["fallback_gains"], ACT_DIM, "fallback_gains", fail)
    if np.any(fallback < eps):
        raise fail(f"fallback_gains: every gain must be >= gain_floor_eps ({eps})")
    var = _float_vector(header["obs_var"], OBS_DIM, "obs_var", fail)
    if np.any(var < 0.0):
        raise fail("obs_var: variances must be >= 0")
    if not isinstance(header["training"], dict):
        raise fail("training: must be a JSON object")
    for key in ("code_version", "created_utc"):
        if not isinstance(header[key], str):
            raise fail(f"{key}: must be a string")
    return {
        "loop": header["loop"],
        "layer_sizes": sizes,
        "activations": list(acts),
        "obs_mean": _float_vector(header["obs_mean"], OBS_DIM, "obs_mean", fail),
        "obs_var": var,
        "clip_obs": _positive_float(header["clip_obs"], "clip_obs", fail),
        "gain_floor_eps": eps,
        "fallback_gains": fallback,
    }


def _check_sizes(value: Any, fail: Callable[[str], PolicyFormatError]) -> list[int]:
    if (
        not isinstance(value, list)
        or len(value) < 2
        or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1 for n in value)
    ):
        raise fail(f"layer_sizes: need a list of >= 2 positive ints, got {value!r}")
    if len(value) > MAX_LAYERS + 1 or max(value) > MAX_WIDTH:
        raise fail(f"layer_sizes: at most {MAX_LAYERS} layers of at most {MAX_WIDTH} units")
    if sum(a * b + b for a, b in itertools.pairwise(value)) > MAX_PARAMETERS:
        raise fail(f"layer_sizes: more than {MAX_PARAMETERS} parameters")
    if value[0] != OBS_DIM:
        raise fail(f"layer_sizes: {value[0]} inputs, the observation [e, ė] has {OBS_DIM}")
    if value[-1] != ACT_DIM:
        raise fail(f"layer_sizes: {value[-1]} outputs, need {ACT_DIM} gains {list(GAIN_ORDER)}")
    return list(value)


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _positive_float(value: Any, key: str, fail: Callable[[str], PolicyFormatError]) -> float:
    if not _is_number(value) or not math.isfinite(value) or value <= 0:
        raise fail(f"{key}: must be a finite number > 0, got {value!r}")
    return float(value)


def _float_vector(value: Any, n: int, key: str, fail: Callable[[str], PolicyFormatError]) -> Array:
    if not isinstance(value, list) or len(value) != n or not all(map(_is_number, value)):
        raise fail(f"{key}: need a list of {n} numbers")
    out = np.array(value, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise fail(f"{key}: values must be finite")
    out.setflags(write=False)
    return out


def _check_arrays(
    arrays: Mapping[str, Array], sizes: Sequence[int], path: Path | str
) -> tuple[tuple[Array, ...], tuple[Array, ...]]:
    n_layers = len(sizes) - 1
    expected = {f"{p}{i}" for i in range(n_layers) for p in "wb"}
    if set(arrays) != expected:
        missing, extra = sorted(expected - set(arrays)), sorted(set(arrays) - expected)
        raise PolicyFormatError(
            path, f"arrays must be {sorted(expected)} (missing {missing}, unexpected {extra})"
        )
    weights: list[Array] = []
    biases: list[Array] = []
    for i in range(n_layers):
        for name, shape in ((f"w{i}", (sizes[i + 1], sizes[i])), (f"b{i}", (sizes[i + 1],))):
            a = np.asarray(arrays[name])
            if a.shape != shape:
                raise PolicyFormatError(
                    path, f"{name}: shape {a.shape}, layer_sizes {list(sizes)} need {shape}"
                )
            if a.dtype.kind not in "fiu":
                raise PolicyFormatError(path, f"{name}: dtype {a.dtype} is not numeric")
            a = a.astype(np.float64)
            if not np.all(np.isfinite(a)):
                raise PolicyFormatError(path, f"{name}: values must be finite")
            a.setflags(write=False)
            (weights if name[0] == "w" else biases).append(a)
    return tuple(weights), tuple(biases)


# --------------------------------------------------------------------------- writing files


def save_policy(
    path: Path | str,
    weights: Sequence[ArrayLike],
    biases: Sequence[ArrayLike],
    activations: Sequence[str],
    *,
    loop: str,
    obs_mean: ArrayLike,
    obs_var: ArrayLike,
    clip_obs: float,
    gain_floor_eps: float,
    fallback_gains: ArrayLike,
    training: Mapping[str, Any] | None = None,
    code_version: str = __version__,
    created_utc: str | None = None,
) -> tuple[Path, Path]:
    """Validate and write ``<stem>.json`` + ``<stem>.npz``; returns their paths.

    ``weights[i]`` has the ``torch.nn.Linear`` layout (out, in). Nothing is written when
    validation fails (:class:`PolicyFormatError`, labelled with the target file).
    """
    json_path, npz_path = policy_paths(path)
    w = [np.asarray(x, dtype=np.float64) for x in weights]
    b = [np.asarray(x, dtype=np.float64) for x in biases]
    if len(w) != len(b) or not w or any(x.ndim != 2 for x in w):
        raise PolicyFormatError(
            npz_path, f"need as many 2-D weight arrays as bias arrays, got {len(w)} and {len(b)}"
        )
    header: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "loop": loop,
        "layer_sizes": [int(w[0].shape[-1]), *(int(x.shape[0]) for x in w)],
        "activations": list(activations),
        "obs_mean": _float_list(obs_mean),
        "obs_var": _float_list(obs_var),
        "clip_obs": float(clip_obs),
        "gain_floor_eps": float(gain_floor_eps),
        "gain_order": list(GAIN_ORDER),
        "fallback_gains": _float_list(fallback_gains),
        "training": dict(training or {}),
        "code_version": code_version,
        "created_utc": created_utc or datetime.now(UTC).isoformat(timespec="seconds"),
    }
    arrays = {f"w{i}": x for i, x in enumerate(w)} | {f"b{i}": x for i, x in enumerate(b)}
    policy_from_parts(header, arrays, json_path, npz_path)
    try:
        text = json.dumps(header, indent=2, allow_nan=False)
    except (TypeError, ValueError) as err:
        raise PolicyFormatError(json_path, f"header is not JSON-serialisable: {err}") from None
    json_path.parent.mkdir(parents=True, exist_ok=True)
    with npz_path.open("wb") as f:
        np.savez(f, **arrays)  # type: ignore[arg-type]
    json_path.write_text(text + "\n", encoding="utf-8")
    return json_path, npz_path


def _float_list(values: ArrayLike) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=np.float64).ravel()]
