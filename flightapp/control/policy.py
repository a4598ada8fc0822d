"""Exported DRL gain policy: file format, validating loader and numpy runtime
(docs/equations.md §10).

A policy is two files that share a stem: ``<stem>.json`` (header) and ``<stem>.npz``
(weights). Only numpy reads them; the trainer writes them through :func:`save` (see
:mod:`flightapp.train.export`), so the flight app never imports torch.

Runtime
    ``χ = [e, ė]`` (6 floats, one drone) →
    ``z = clip((χ − obs_mean) / sqrt(obs_var + 1e-8), −clip_obs, clip_obs)`` →
    MLP ``a = f_L(W_L … f_1(W_1 z + b_1) … + b_L)`` (9 raw outputs) →
    ``g = ReLU(a) + gain_floor_eps``, in the order k1 (x, y, z), k2 (x, y, z), k4 (x, y, z).
    k3 stays the configured value. A row holding NaN, or whose output is not finite (only
    possible with absurd weights), gets ``fallback_gains`` instead and is counted in
    :class:`FallbackCounters`; ±inf inputs are finite after the clip. Every gain returned
    is finite and ``>= gain_floor_eps``.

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
    ``gain_order``      exactly :data:`GAIN_ORDER` (``"k1_x", …, "k4_z"``), a guard against
                        a reordered action vector.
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

import itertools
import json
import logging
import math
import re
import zlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final
from zipfile import BadZipFile, ZipFile

import numpy as np
from numpy.typing import ArrayLike, NDArray

from flightapp import __version__
from flightapp.control.fntsmc import SmcGains

Array = NDArray[np.float64]

logger = logging.getLogger(__name__)

FORMAT_VERSION: Final = 1
OBS_DIM: Final = 6
ACT_DIM: Final = 9
VAR_EPS: Final = 1e-8
LOOPS: Final = ("position", "attitude")
GAIN_ORDER: Final = tuple(f"{k}_{axis}" for k in ("k1", "k2", "k4") for axis in "xyz")
ADAPTABLE: Final = ("k1", "k2", "k4")

_ACTIVATIONS: Final[dict[str, Callable[[Array], Array]]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "linear": lambda x: x,
}
ACTIVATIONS: Final = tuple(_ACTIVATIONS)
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


@dataclass
class FallbackCounters:
    """Rows answered with the fallback gains since the policy was loaded."""

    nan_inputs: int = 0
    nonfinite_outputs: int = 0


@dataclass(frozen=True, eq=False)
class GainPolicy:
    """A validated gain policy; build it with :meth:`load` (or :meth:`from_parts`)."""

    weights: tuple[Array, ...]
    biases: tuple[Array, ...]
    activations: tuple[str, ...]
    obs_mean: Array
    obs_var: Array
    clip_obs: float
    eps: float
    fallback_gains: Array
    loop: str
    header: Mapping[str, Any]
    counters: FallbackCounters = field(default_factory=FallbackCounters)
    _obs_std: Array = field(init=False, repr=False)  # sqrt(obs_var + 1e-8), once

    def __post_init__(self) -> None:
        object.__setattr__(self, "_obs_std", np.sqrt(self.obs_var + VAR_EPS))

    @property
    def nan_fallbacks(self) -> int:
        """Rows that held NaN and got the fallback gains."""
        return self.counters.nan_inputs

    @property
    def layer_sizes(self) -> tuple[int, ...]:
        return (self.weights[0].shape[1], *(w.shape[0] for w in self.weights))

    @staticmethod
    def load(path: Path | str, loop: str | None = None) -> GainPolicy:
        """Read and validate ``<stem>.json`` + ``<stem>.npz``; ``path`` is either or the stem.

        With ``loop`` given, a policy trained for the other loop is rejected.
        """
        json_path, npz_path = policy_paths(path)
        header = _read_header(json_path)
        sizes = _check_header(header, json_path)["layer_sizes"]
        arrays = _read_arrays(npz_path, expected_shapes(sizes))
        policy = GainPolicy.from_parts(header, arrays, json_path, npz_path)
        if loop is not None and policy.loop != loop:
            raise PolicyFormatError(json_path, f"loop is {policy.loop!r}, expected {loop!r}")
        return policy

    @staticmethod
    def from_parts(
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

    def normalise(self, obs: ArrayLike) -> Array:
        """``clip((χ − mean) / sqrt(var + 1e-8), ±clip_obs)`` of ``obs`` (R, 6); NaN stays."""
        x = _obs_rows(obs)
        with np.errstate(invalid="ignore"):
            z = (x - self.obs_mean) / self._obs_std
        return np.clip(z, -self.clip_obs, self.clip_obs)

    def forward(self, z: Array) -> Array:
        """The MLP on already normalised rows ``z`` (R, 6) → raw outputs (R, 9)."""
        x = z
        with np.errstate(over="ignore", invalid="ignore"):
            for w, b, act in zip(self.weights, self.biases, self.activations, strict=True):
                x = _ACTIVATIONS[act](x @ w.T + b)
        return x

    def evaluate_raw(self, obs: ArrayLike) -> Array:
        """Raw outputs ``a`` (R, 9) for ``obs`` (R, 6): normalise + MLP, no floor, no fallback."""
        return self.forward(self.normalise(obs))

    def gains(self, obs: ArrayLike) -> Array:
        """Gains (R, 9) in :data:`GAIN_ORDER` for observations ``χ`` (R, 6).

        Always finite and ``>= eps``; NaN rows (and rows whose output overflowed) get the
        fallback gains and are counted in :attr:`counters`.
        """
        z = self.normalise(obs)
        nan_rows = np.isnan(z).any(axis=1)
        any_nan = bool(nan_rows.any())
        if any_nan:
            z[nan_rows] = 0.0
        with np.errstate(over="ignore", invalid="ignore"):
            g = np.maximum(self.forward(z), 0.0) + self.eps
        finite = np.isfinite(g).all(axis=1)
        if not any_nan and finite.all():  # every period in flight: nothing to replace
            return g
        bad_out = ~finite & ~nan_rows
        g[nan_rows | bad_out] = self.fallback_gains
        self._count(int(nan_rows.sum()), int(bad_out.sum()))
        return g

    def _count(self, n_nan: int, n_bad: int) -> None:
        c = self.counters
        if n_nan and c.nan_inputs == 0:
            logger.warning(
                "gain policy (%s loop): NaN observation, using fallback gains", self.loop
            )
        if n_bad and c.nonfinite_outputs == 0:
            logger.warning("gain policy (%s loop): non-finite output, using fallback", self.loop)
        c.nan_inputs += n_nan
        c.nonfinite_outputs += n_bad


def _obs_rows(obs: ArrayLike) -> Array:
    x = np.array(obs, dtype=np.float64, ndmin=2)
    if x.ndim != 2 or x.shape[1] != OBS_DIM:
        raise ValueError(f"gain policy observations must have shape (R, {OBS_DIM}), got {x.shape}")
    return x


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
        if act not in _ACTIVATIONS:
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


def save(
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
    GainPolicy.from_parts(header, arrays, json_path, npz_path)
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


# --------------------------------------------------------------------------- gain source


class PolicyGainSource:
    """A :class:`flightapp.control.loops.GainSource` driven by a :class:`GainPolicy`.

    Each row of ``(e, ė)`` (R, 3) is one drone's observation ``[e, ė]``. The gains named
    in ``adapted`` come from the policy per drone and axis; the others, k3 and the sign
    boundary come from ``base``. (The authors adapted only k4 of the position loop at run
    time: ``adapted=("k4",)``.) ``last_gains`` (R, 9) holds the gains applied last, in
    :data:`GAIN_ORDER`, for logging.
    """

    def __init__(
        self, policy: GainPolicy, base: SmcGains, adapted: Sequence[str] = ADAPTABLE
    ) -> None:
        unknown = set(adapted) - set(ADAPTABLE)
        if unknown or not adapted:
            raise ValueError(f"adapted gains must be a non-empty subset of {ADAPTABLE}")
        self.policy = policy
        self.base = base
        self.adapted = tuple(adapted)
        self.last_gains: Array = np.zeros((0, ACT_DIM))

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        one_row = np.ndim(e) == 1
        if one_row:  # one drone (the flight app): its observation as one row, directly
            g = self.policy.gains(np.concatenate((e, e_dot)).reshape(1, 2 * len(e)))
        else:
            g = self.policy.gains(np.concatenate([e, e_dot], axis=1))
        rows = g.shape[0]
        ks: dict[str, Array] = {}
        for j, name in enumerate(ADAPTABLE):
            if name in self.adapted:
                ks[name] = g[:, 3 * j : 3 * j + 3]
            else:
                ks[name] = np.broadcast_to(getattr(self.base, name), (rows, 3)).copy()
        # Every gain adapted (the deployed policies): the policy's rows are the log's already.
        every = len(self.adapted) == len(ADAPTABLE)
        self.last_gains = g if every else np.concatenate([ks[k] for k in ADAPTABLE], axis=1)
        if one_row:
            ks = {k: v[0] for k, v in ks.items()}
            k3 = self.base.k3.copy()
        else:
            k3 = np.broadcast_to(self.base.k3, (rows, 3)).copy()
        return SmcGains(
            k1=ks["k1"], k2=ks["k2"], k3=k3, k4=ks["k4"], sign_boundary=self.base.sign_boundary
        )
