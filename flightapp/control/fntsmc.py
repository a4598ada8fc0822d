"""Fast nonsingular terminal sliding-mode laws (docs/equations.md §6 rotational, §7 translational).

Both loops share the surface ``s = e + k1 sig^{p1/p2}(e) + k2 sig^{p3/p4}(ė)`` and the
reaching law ``k3 sgn(s) + k4 sig^{p5/p6}(s)``; only the equivalent control differs.
Gains are arrays broadcastable to (N, 3) so a gain policy can set them per drone and axis.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from flightapp.control.sig import sig, smooth_sign
from flightapp.model.dynamics import (
    EulerTrig,
    body_rates,
    cross,
    euler_rate_dot_times,
    euler_rates,
)
from flightapp.model.frames import wrap_angle

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SmcExponents:
    """Odd integers ``p1..p6``; the paper uses (9, 7, 5, 3, 7, 5) for both loops."""

    p1: int = 9
    p2: int = 7
    p3: int = 5
    p4: int = 3
    p5: int = 7
    p6: int = 5

    def __post_init__(self) -> None:
        values = (self.p1, self.p2, self.p3, self.p4, self.p5, self.p6)
        if min(values) <= 0:
            raise ValueError(f"sliding-mode exponents must be positive, got {values}")
        if not 1.0 < self.p3 / self.p4 < 2.0:
            raise ValueError("sliding-mode exponents need 1 < p3/p4 < 2 (nonsingular surface)")
        # The paper also asks p1/p2 > p3/p4 but its own values give 9/7 < 5/3
        # (docs/equations.md §6): we keep the paper's values and do not enforce that inequality.


@dataclass(frozen=True)
class SmcGains:
    """Positive gains ``k1..k4`` (each a scalar or a per-axis 3-vector) and the sign boundary.

    ``sign_boundary`` is ε of ``sgn(s) ≈ tanh(s/ε)``; 0 selects the exact sign.
    """

    k1: Array
    k2: Array
    k3: Array
    k4: Array
    sign_boundary: float = 0.05

    @staticmethod
    def of(
        k1: float | Array,
        k2: float | Array,
        k3: float | Array,
        k4: float | Array,
        sign_boundary: float = 0.05,
    ) -> SmcGains:
        gains = [
            np.broadcast_to(np.asarray(k, dtype=np.float64), (3,)).copy() for k in (k1, k2, k3, k4)
        ]
        for name, k in zip(("k1", "k2", "k3", "k4"), gains, strict=True):
            if not np.all(np.isfinite(k)) or np.any(k <= 0.0):
                raise ValueError(f"sliding-mode gain {name} must be finite and > 0, got {k}")
        if not (math.isfinite(sign_boundary) and sign_boundary >= 0.0):
            raise ValueError(f"sign boundary must be finite and >= 0, got {sign_boundary}")
        return SmcGains(gains[0], gains[1], gains[2], gains[3], sign_boundary)


def sliding_surface(e: Array, e_dot: Array, k1: Array, k2: Array, ex: SmcExponents) -> Array:
    """``s = e + k1 sig^{p1/p2}(e) + k2 sig^{p3/p4}(ė)``."""
    return _surface(e, np.abs(e), np.abs(e_dot), np.sign(e_dot), k1, k2, ex)


def _surface(
    e: Array, abs_e: Array, abs_ed: Array, sign_ed: Array, k1: Array, k2: Array, ex: SmcExponents
) -> Array:
    """:func:`sliding_surface` given ``|e|``, ``|ė|`` and ``sgn ė`` (``sig^a(x) = sgn x |x|^a``)."""
    return (
        e
        + k1 * (np.sign(e) * abs_e ** (ex.p1 / ex.p2))
        + k2 * (sign_ed * abs_ed ** (ex.p3 / ex.p4))
    )


def _surface_terms(
    e: Array, e_dot: Array, k1: Array, k2: Array, ex: SmcExponents
) -> tuple[Array, Array]:
    """``(s, c)``: the surface ``s`` (:func:`sliding_surface`) and the cancellation
    ``c = (p4/(k2 p3)) sig^{2−p3/p4}(ė) ∘ (1 + (k1 p1/p2) |e|^{p1/p2−1})`` of the ``ė``
    terms of ``ṡ`` (the corrected (19)/(31)), taking ``|e|``, ``|ė|`` and ``sgn ė`` once."""
    r12, r34 = ex.p1 / ex.p2, ex.p3 / ex.p4
    if r12 < 1.0:
        raise ValueError(f"abs_pow exponent must be >= 0, got {r12 - 1.0}")
    abs_e, abs_ed, sign_ed = np.abs(e), np.abs(e_dot), np.sign(e_dot)
    s = _surface(e, abs_e, abs_ed, sign_ed, k1, k2, ex)
    cancellation = (
        (ex.p4 / (k2 * ex.p3))
        * (sign_ed * abs_ed ** (2.0 - r34))
        * (1.0 + k1 * r12 * abs_e ** (r12 - 1.0))
    )
    return s, cancellation


def _reaching(
    s: Array, gains_k3: Array, gains_k4: Array, boundary: float, ex: SmcExponents
) -> Array:
    """``k3 sgn(s) + k4 sig^{p5/p6}(s)``."""
    return gains_k3 * smooth_sign(s, boundary) + gains_k4 * sig(s, ex.p5 / ex.p6)


@dataclass(frozen=True)
class TranslationalTerms:
    """Known terms of the consensus error dynamics (12) for the drones being controlled.

    ``gain`` (N,) is ``d_i + b_i``; ``lambda0`` (N, 3) is Λ_i0 (11) built from neighbours'
    data; ``drag_over_mass`` is ``k_t / m_i`` (nominal mass).
    """

    gain: Array
    lambda0: Array
    vel: Array
    drag_over_mass: float


def translational_fntsmc(
    e: Array,
    e_dot: Array,
    terms: TranslationalTerms,
    z3_own: Array,
    z3_neighbour_sum: Array,
    gains: SmcGains,
    ex: SmcExponents,
) -> tuple[Array, Array]:
    """Consensus FNTSMC (corrected eqs. 30–33): returns ``(u, s)``.

    ``u`` (N, 3) is the virtual acceleration of model (5); ``z3_own`` is Δ̂_i and
    ``z3_neighbour_sum`` is ``Σ_j a_ij Δ̂_j`` (zeros when the loop runs without observer).
    """
    gain = terms.gain[:, None]
    s, cancellation = _surface_terms(e, e_dot, gains.k1, gains.k2, ex)
    u_eq = (gain * terms.drag_over_mass * terms.vel + terms.lambda0 - cancellation) / gain
    u_sw = (
        -(
            gain * z3_own
            - z3_neighbour_sum
            + _reaching(s, gains.k3, gains.k4, gains.sign_boundary, ex)
        )
        / gain
    )
    return u_eq + u_sw, s


@dataclass(frozen=True)
class RotationalTerms:
    """Model terms of the rotational error dynamics ``ë = A_ρ + B_ρ τ + Δ_ρ``."""

    e: Array
    e_dot: Array
    a_rho: Array
    trig: EulerTrig
    inertia: Array  # (3,)

    def b_times(self, torque: Array) -> Array:
        """``B_ρ τ = W J⁻¹ τ``: the input term of the observer model ``f = A_ρ + B_ρ τ``."""
        return euler_rates(self.trig, torque / self.inertia)


def rotational_terms(
    rho: Array, omega: Array, rho_d: Array, rho_d_dot: Array, inertia: Array, drag_rot: float
) -> RotationalTerms:
    """Errors and ``A_ρ = Ẇ ω + W f_ρ`` with ``f_ρ = −J⁻¹ [k_r ω + ω × (J ω)]``."""
    trig = EulerTrig.of(rho)
    rho_dot = euler_rates(trig, omega)
    f_rho = -(drag_rot * omega + cross(omega, inertia * omega)) / inertia
    a_rho = euler_rate_dot_times(trig, rho_dot, omega) + euler_rates(trig, f_rho)
    return RotationalTerms(
        e=wrap_angle(rho - rho_d),
        e_dot=rho_dot - rho_d_dot,
        a_rho=a_rho,
        trig=trig,
        inertia=inertia,
    )


def rotational_fntsmc(
    rho: Array, terms: RotationalTerms, z3: Array, gains: SmcGains, ex: SmcExponents
) -> tuple[Array, Array]:
    """Rotational FNTSMC (corrected eqs. 18–21): returns ``(τ, s)``.

    ``τ = B_ρ⁻¹ [−A_ρ − cancellation − z3 − k3 sgn(s) − k4 sig(s)]`` with
    ``B_ρ⁻¹ = J W⁻¹`` in closed form.
    """
    e, e_dot = terms.e, terms.e_dot
    s, cancellation = _surface_terms(e, e_dot, gains.k1, gains.k2, ex)
    v = -terms.a_rho - cancellation - z3 - _reaching(s, gains.k3, gains.k4, gains.sign_boundary, ex)
    torque = terms.inertia * body_rates(terms.trig, v)
    return torque, s
