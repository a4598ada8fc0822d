"""Fixed-time settling bound, Lemma 2 in the form of Polyakov (2011) (docs/equations.md §13)."""

from __future__ import annotations


def fixed_time_bound(a: float, b: float, p: float, q: float, k: float) -> float:
    """Upper bound on the settling time of ``V̇ ≤ −(a V^p + b V^q)^k``:

    ``T ≤ 1/(a^k (1 − pk)) + 1/(b^k (qk − 1))`` for ``a, b, p, q, k > 0``, ``pk < 1``, ``qk > 1``,
    whatever the initial state.
    """
    if min(a, b, p, q, k) <= 0.0:
        raise ValueError("fixed-time bound needs a, b, p, q, k > 0")
    if not p * k < 1.0 < q * k:
        raise ValueError(f"fixed-time bound needs p·k < 1 < q·k, got p·k={p * k}, q·k={q * k}")
    return float(1.0 / (a**k * (1.0 - p * k)) + 1.0 / (b**k * (q * k - 1.0)))
