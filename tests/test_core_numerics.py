"""Numerical properties of the pure control core (docs/equations.md §2, §3, §4–§8, §13).

Every check compares the code with an independent computation: a finite difference, a
closed-form solution, an explicit rotation matrix, a plain loop over the printed equation,
or the plant integrating the controller's own output. Random draws are seeded.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flightapp.control.bounds import fixed_time_bound
from flightapp.control.consensus import ConsensusRows, consensus_error, lambda0
from flightapp.control.fntsmc import (
    SmcExponents,
    SmcGains,
    TranslationalTerms,
    rotational_fntsmc,
    rotational_terms,
    sliding_surface,
    translational_fntsmc,
)
from flightapp.control.ftdo import (
    FAR_EXPONENTS,
    NEAR_EXPONENTS,
    FixedTimeObserver,
    FtdoParams,
)
from flightapp.control.graph import GraphError, make_graph
from flightapp.control.mapping import MappingLimits, attitude_thrust_from_accel
from flightapp.control.sig import abs_pow, clip_norm, sig, smooth_sign
from flightapp.control.trajectory import SineSignals
from flightapp.model.dynamics import (
    OMEGA,
    RHO,
    VEL,
    PlantInputs,
    VehicleParams,
    derivative,
    euler_rate_matrix,
    euler_rate_matrix_dot,
    euler_rate_matrix_inv,
    hover_state,
    rk4_step,
    thrust_direction,
)

PARAMS = VehicleParams()

# s1, paper eq. 46: star around drone 1, which alone hears the leader.
S1_ADJACENCY: list[list[float]] = [
    [0, 1, 1, 1, 1, 1],
    [1, 0, 0, 0, 0, 0],
    [1, 0, 0, 0, 0, 0],
    [1, 0, 0, 0, 0, 0],
    [1, 0, 0, 0, 0, 0],
    [1, 0, 0, 0, 0, 0],
]
S1_LEADER: list[float] = [1, 0, 0, 0, 0, 0]


def _inputs(
    n: int,
    thrust_n: np.ndarray,
    torque_n_m: np.ndarray | None = None,
    torque_dist_n_m: np.ndarray | None = None,
    mass_delta_kg: np.ndarray | None = None,
) -> PlantInputs:
    zeros = np.zeros((n, 3))
    return PlantInputs(
        thrust_n=np.asarray(thrust_n, dtype=np.float64),
        torque_n_m=zeros if torque_n_m is None else torque_n_m,
        force_dist_n=zeros.copy(),
        torque_dist_n_m=zeros.copy() if torque_dist_n_m is None else torque_dist_n_m,
        mass_delta_kg=np.zeros(n) if mass_delta_kg is None else mass_delta_kg,
    )


def _random_attitudes(rng: np.random.Generator, n: int, tilt: float = 1.2) -> np.ndarray:
    rho = np.empty((n, 3))
    rho[:, :2] = rng.uniform(-tilt, tilt, (n, 2))
    rho[:, 2] = rng.uniform(-np.pi, np.pi, n)
    return rho


def _rotation_zyx(rho: np.ndarray) -> np.ndarray:
    """``R = Rz(ψ) Ry(θ) Rx(φ)`` built from elementary rotations, shape (N, 3, 3)."""
    out = []
    for phi, theta, psi in rho:
        cx, sx = math.cos(phi), math.sin(phi)
        cy, sy = math.cos(theta), math.sin(theta)
        cz, sz = math.cos(psi), math.sin(psi)
        rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
        ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
        rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
        out.append(rz @ ry @ rx)
    return np.array(out)


# ---------------------------------------------------------------------------------------
# 1. Hover equilibrium (docs/equations.md §2)
# ---------------------------------------------------------------------------------------


def test_hover_derivative_is_zero_and_rk4_stays_at_rest() -> None:
    rng = np.random.default_rng(1)
    n = 5
    x0 = hover_state(rng.uniform(-10.0, 10.0, (n, 3)))
    x0[:, RHO.start + 2] = rng.uniform(-np.pi, np.pi, n)  # level, any yaw
    inputs = _inputs(n, np.full(n, PARAMS.hover_thrust_n))

    np.testing.assert_allclose(derivative(PARAMS, x0, inputs), 0.0, rtol=0.0, atol=1e-12)

    x = x0.copy()
    for _ in range(1000):
        x = rk4_step(PARAMS, x, inputs, 0.01)
    np.testing.assert_allclose(x, x0, rtol=0.0, atol=1e-9)


def test_hover_with_mass_change_needs_the_changed_weight() -> None:
    n = 3
    dm = np.array([-0.2, 0.0, 0.2])
    x0 = hover_state(np.zeros((n, 3)))
    hover = _inputs(n, (PARAMS.mass_kg + dm) * PARAMS.gravity_m_s2, mass_delta_kg=dm)
    np.testing.assert_allclose(derivative(PARAMS, x0, hover), 0.0, atol=1e-12)

    # Nominal thrust with a changed mass: the vertical acceleration is T/(m+Δm) − g.
    nominal = _inputs(n, np.full(n, PARAMS.hover_thrust_n), mass_delta_kg=dm)
    acc_z = derivative(PARAMS, x0, nominal)[:, VEL.start + 2]
    expected = PARAMS.hover_thrust_n / (PARAMS.mass_kg + dm) - PARAMS.gravity_m_s2
    np.testing.assert_allclose(acc_z, expected, rtol=1e-12, atol=1e-12)
    assert acc_z[0] > 0.0 > acc_z[2]


def test_derivative_matches_matrix_form_of_eq1() -> None:
    """The component-wise hot path against eq. (1) written with A(ρ), W(ρ) and np.cross."""
    rng = np.random.default_rng(13)
    n = 50
    x = np.empty((n, 12))
    x[:, :6] = rng.normal(size=(n, 6)) * 3.0
    x[:, RHO] = _random_attitudes(rng, n)
    x[:, OMEGA] = rng.normal(size=(n, 3)) * 2.0
    inputs = PlantInputs(
        thrust_n=rng.uniform(0.0, 20.0, n),
        torque_n_m=rng.normal(size=(n, 3)) * 0.1,
        force_dist_n=rng.normal(size=(n, 3)),
        torque_dist_n_m=rng.normal(size=(n, 3)) * 0.01,
        mass_delta_kg=rng.uniform(-0.2, 0.2, n),
    )
    params = VehicleParams(drag_trans_n_s_m=0.3, drag_rot_n_m_s=0.02)  # visible drag terms
    vel, rho, omega = x[:, VEL], x[:, RHO], x[:, OMEGA]
    mass = (params.mass_kg + inputs.mass_delta_kg)[:, None]
    j = params.inertia
    acc = (
        inputs.thrust_n[:, None] * thrust_direction(rho)
        - params.drag_trans_n_s_m * vel
        + inputs.force_dist_n
    ) / mass - np.array([0.0, 0.0, params.gravity_m_s2])
    rho_dot = np.einsum("nij,nj->ni", euler_rate_matrix(rho), omega)
    omega_dot = (
        -params.drag_rot_n_m_s * omega
        - np.cross(omega, j * omega)
        + inputs.torque_dist_n_m
        + inputs.torque_n_m
    ) / j
    want = np.concatenate([vel, acc, rho_dot, omega_dot], axis=1)
    np.testing.assert_allclose(derivative(params, x, inputs), want, rtol=1e-12, atol=1e-12)


def test_rk4_step_is_fourth_order() -> None:
    """Halving dt cuts the error after 1 s of a tumbling, accelerating flight by ~2⁴."""
    rng = np.random.default_rng(14)
    n = 4
    x0 = hover_state(rng.normal(size=(n, 3)))
    x0[:, VEL] = rng.normal(size=(n, 3))
    x0[:, RHO] = _random_attitudes(rng, n, tilt=0.5)
    x0[:, OMEGA] = rng.normal(size=(n, 3))
    inputs = _inputs(n, rng.uniform(5.0, 12.0, n), rng.normal(size=(n, 3)) * 2e-3)

    def fly(dt: float) -> np.ndarray:
        x = x0.copy()
        for _ in range(round(1.0 / dt)):
            x = rk4_step(PARAMS, x, inputs, dt)
        return x

    reference = fly(1.0 / 1600)
    err_coarse = np.abs(fly(1.0 / 50) - reference).max()
    err_fine = np.abs(fly(1.0 / 100) - reference).max()
    assert err_coarse > 1e-9  # the flight is not trivially integrable
    assert 12.0 < err_coarse / err_fine < 20.0


# ---------------------------------------------------------------------------------------
# 2. Attitude kinematics: A(ρ), W, Ẇ, W⁻¹ (docs/equations.md §2, §6)
# ---------------------------------------------------------------------------------------


def test_thrust_direction_is_third_column_of_rz_ry_rx() -> None:
    rho = _random_attitudes(np.random.default_rng(2), 200, tilt=np.pi)
    np.testing.assert_allclose(thrust_direction(rho), _rotation_zyx(rho)[:, :, 2], atol=1e-14)


def test_euler_rate_matrix_dot_matches_central_difference() -> None:
    rng = np.random.default_rng(3)
    n = 500
    rho0 = _random_attitudes(rng, n)
    rho_dot = rng.uniform(-3.0, 3.0, (n, 3))
    h = 1e-5
    fd = (euler_rate_matrix(rho0 + h * rho_dot) - euler_rate_matrix(rho0 - h * rho_dot)) / (2 * h)
    analytic = euler_rate_matrix_dot(rho0, rho_dot)
    scale = 1.0 + np.abs(analytic).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(fd - analytic) <= 1e-6 * scale)


def test_euler_rate_matrix_inverse() -> None:
    rho = _random_attitudes(np.random.default_rng(4), 500)
    eye = np.broadcast_to(np.eye(3), (500, 3, 3))
    np.testing.assert_allclose(euler_rate_matrix_inv(rho) @ euler_rate_matrix(rho), eye, atol=1e-12)
    np.testing.assert_allclose(euler_rate_matrix(rho) @ euler_rate_matrix_inv(rho), eye, atol=1e-12)


def test_euler_rates_from_w_reproduce_body_rates() -> None:
    """``ρ̇ = W ω`` with ω in the body frame means ``Ṙ = R [ω]×`` for ``R = Rz Ry Rx``."""
    rng = np.random.default_rng(5)
    n = 200
    rho = _random_attitudes(rng, n)
    omega = rng.uniform(-2.0, 2.0, (n, 3))
    rho_dot = np.einsum("nij,nj->ni", euler_rate_matrix(rho), omega)
    h = 1e-6
    r_dot = (_rotation_zyx(rho + h * rho_dot) - _rotation_zyx(rho - h * rho_dot)) / (2 * h)
    rotation = _rotation_zyx(rho)
    omega_hat = np.einsum("nij,nik->njk", rotation, r_dot)  # Rᵀ Ṙ = [ω]×
    recovered = np.stack([omega_hat[:, 2, 1], omega_hat[:, 0, 2], omega_hat[:, 1, 0]], axis=1)
    np.testing.assert_allclose(recovered, omega, atol=1e-6)


# ---------------------------------------------------------------------------------------
# 3. Attitude and thrust from the virtual acceleration (docs/equations.md §8, eq. 6)
# ---------------------------------------------------------------------------------------


def test_mapping_is_inverted_by_the_plant() -> None:
    rng = np.random.default_rng(6)
    n = 400
    u = np.empty((n, 3))
    u[:, :2] = rng.uniform(-6.0, 6.0, (n, 2))
    u[:, 2] = rng.uniform(-5.0, 8.0, n)  # u_z + g >= 4.8 > min vertical accel
    yaw = rng.uniform(-np.pi, np.pi, n)
    limits = MappingLimits(tilt_max_rad=1.5, thrust_max_n=1e6)
    rho_d, thrust = attitude_thrust_from_accel(u, yaw, PARAMS.mass_kg, PARAMS.gravity_m_s2, limits)

    assert np.all(np.abs(rho_d[:, :2]) < 1.5)  # nothing was clipped
    np.testing.assert_array_equal(rho_d[:, 2], yaw)
    x = hover_state(np.zeros((n, 3)))
    x[:, RHO] = rho_d
    acc = derivative(PARAMS, x, _inputs(n, thrust))[:, VEL]
    np.testing.assert_allclose(acc, u, rtol=0.0, atol=1e-9)


def test_mapping_clips_tilt_and_thrust() -> None:
    m, g = PARAMS.mass_kg, PARAMS.gravity_m_s2
    limits = MappingLimits(tilt_max_rad=np.pi / 3, thrust_max_n=20.0, min_vertical_accel_m_s2=0.5)
    u = np.array(
        [
            [50.0, 0.0, 0.0],  # pitch request atan(50/9.8) ≈ 1.38 rad, thrust ≈ 40.8 N
            [0.0, 50.0, 0.0],  # roll request −asin(50/‖u+g‖) ≈ −1.38 rad
            [-50.0, 0.0, 0.0],
            [0.0, 0.0, -100.0],  # free fall request: u_z + g floored at 0.5 m/s²
            [0.0, 0.0, 1.0],  # within limits
        ]
    )
    yaw = np.zeros(5)
    rho_d, thrust = attitude_thrust_from_accel(u, yaw, m, g, limits)
    tilt = np.pi / 3
    np.testing.assert_allclose(rho_d[0], [0.0, tilt, 0.0], atol=1e-15)
    np.testing.assert_allclose(rho_d[1], [-tilt, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(rho_d[2], [0.0, -tilt, 0.0], atol=1e-15)
    np.testing.assert_allclose(rho_d[3:], 0.0, atol=1e-15)
    np.testing.assert_allclose(thrust[:3], 20.0)
    np.testing.assert_allclose(thrust[3], m * 0.5)
    np.testing.assert_allclose(thrust[4], m * (g + 1.0))
    assert np.all((thrust >= 0.0) & (thrust <= limits.thrust_max_n))

    # Yaw rotates the request into the heading frame: at ψ = π/2 a +x request is a roll.
    rho_yaw, _ = attitude_thrust_from_accel(u[:1], np.array([np.pi / 2]), m, g, limits)
    np.testing.assert_allclose(rho_yaw[0], [tilt, 0.0, np.pi / 2], atol=1e-12)


def test_mapping_is_finite_for_any_request() -> None:
    """A saturated request must give a clipped attitude, never NaN (docs/equations.md §8:
    clip φ_d, θ_d)."""
    mag = np.logspace(3, 12, 400)
    u = np.stack([mag, -mag, np.full_like(mag, -1e3)], axis=1)
    limits = MappingLimits()
    with np.errstate(invalid="ignore"):
        rho_d, thrust = attitude_thrust_from_accel(
            u, np.full(mag.size, np.pi / 4), PARAMS.mass_kg, PARAMS.gravity_m_s2, limits
        )
    assert np.all(np.isfinite(rho_d)) and np.all(np.isfinite(thrust))
    np.testing.assert_allclose(rho_d[:, 0], limits.tilt_max_rad)
    np.testing.assert_allclose(thrust, limits.thrust_max_n)


# ---------------------------------------------------------------------------------------
# 4. Fixed-time disturbance observer (docs/equations.md §5)
# ---------------------------------------------------------------------------------------

# A double integrator ÿ = f(t) + Δ(t) with closed-form y(t), so the "true" system is exact.
F_AMP = np.array([1.5, -0.8, 1.0])
F_W = np.array([1.0, 2.0, 3.0])
DELTA0 = np.array([0.7, -1.2, 2.0])
DELTA_AMP = np.array([0.3, 0.3, -0.3])
DELTA_W = 0.5  # rad/s: "slowly varying" against observer poles at −4
Y0 = np.array([0.3, -0.2, 1.0])
V0 = np.array([0.5, 0.0, -0.4])


def _f(t: float) -> np.ndarray:
    return F_AMP * np.sin(F_W * t)


def _delta(t: float, varying: bool) -> np.ndarray:
    return DELTA0 + (DELTA_AMP * np.sin(DELTA_W * t) if varying else 0.0)


def _y(t: float, varying: bool) -> np.ndarray:
    """``y(t) = y0 + v0 t + ∬ f + ∬ Δ`` in closed form (zero initial values of the integrals)."""
    y = Y0 + V0 * t + F_AMP * (t / F_W - np.sin(F_W * t) / F_W**2) + DELTA0 * t**2 / 2
    if varying:
        y = y + DELTA_AMP * (t / DELTA_W - np.sin(DELTA_W * t) / DELTA_W**2)
    out: np.ndarray = y
    return out


def _run_observer(
    varying: bool, dt: float, duration: float = 10.0, y_offset: float = 0.0
) -> tuple[np.ndarray, np.ndarray, float]:
    """Returns (times, z3 − Δ at those times, initial ‖ē‖)."""
    obs = FixedTimeObserver(FtdoParams(omega=(4.0, 4.0, 4.0)), 1)
    obs.reset((_y(0.0, varying) + y_offset)[None])
    initial_err = float(np.linalg.norm(_y(0.0, varying) - obs.z1[0]))
    steps = round(duration / dt)
    times, errors = np.empty(steps), np.empty((steps, 3))
    for k in range(steps):
        t = k * dt
        z3 = obs.update(_y(t, varying)[None], _f(t)[None], dt)[0]
        times[k] = (k + 1) * dt  # the update advances the estimate to t + dt
        errors[k] = z3 - _delta(times[k], varying)
    return times, errors, initial_err


# Tolerance: 5 % of ‖Δ‖ (≈ 0.12). The explicit-Euler observer with fractional exponents
# chatters at a level proportional to dt (≈ 0.044 at dt = 0.01, ≈ 0.021 at 0.005), so 5 %
# holds with a margin of ~2.5× at the flight app's period while a wrong sign, gain or model
# term (an error of order ‖Δ‖ or ‖f‖) fails it.
FTDO_REL_TOL = 0.05


@pytest.mark.parametrize("varying", [False, True], ids=["constant", "slow-sine"])
def test_ftdo_tracks_disturbance_after_two_seconds(varying: bool) -> None:
    times, errors, _ = _run_observer(varying, dt=0.01)
    after = times >= 2.0 - 1e-9
    delta_norm = np.linalg.norm(np.array([_delta(t, varying) for t in times[after]]), axis=1)
    assert np.all(np.linalg.norm(errors[after], axis=1) < FTDO_REL_TOL * delta_norm)
    # ... and it is not already right at the start (z3 starts from 0).
    assert np.linalg.norm(errors[0]) > 0.5 * np.linalg.norm(DELTA0)


def test_ftdo_discretisation_error_shrinks_with_the_period() -> None:
    worst = []
    for dt in (0.01, 0.005):
        times, errors, _ = _run_observer(False, dt=dt, duration=6.0)
        worst.append(np.linalg.norm(errors[times >= 2.0 - 1e-9], axis=1).max())
    assert worst[1] < 0.75 * worst[0]


@pytest.mark.parametrize("y_offset", [2.0, 20.0])
def test_ftdo_converges_from_a_large_initial_error(y_offset: float) -> None:
    times, errors, initial_err = _run_observer(False, dt=0.01, duration=6.0, y_offset=y_offset)
    assert initial_err > FtdoParams().switch_threshold  # it starts on the far exponents
    assert np.all(np.isfinite(errors))
    late = times >= 4.0 - 1e-9
    assert np.all(np.linalg.norm(errors[late], axis=1) < FTDO_REL_TOL * np.linalg.norm(DELTA0))


def test_ftdo_exponent_switch_one_step() -> None:
    """One update with z = 0 and f = 0 is ``z_k ← dt m_k sig^{a_k}(ē)``; the exponents are
    the far set when ‖ē‖ > e* (per drone) and the near set when ‖ē‖ <= e*."""
    # e* = 5/8 and a (3/8, 4/8, 0) error: every square and sum is exact in binary, so
    # "on the threshold" does not depend on how the norm is computed.
    params = FtdoParams(omega=(2.0, 3.0, 5.0), switch_threshold=0.625)
    m = params.coefficients
    err = np.array(
        [
            [0.375, -0.5, 0.0],  # norm 0.625: on the threshold → near
            [0.375, -0.5, 0.01],  # norm ≈ 0.6251 → far
            [-0.1, 0.2, -0.05],  # near
            [-3.0, 2.0, 1.0],  # far
        ]
    )
    expected_sets = [NEAR_EXPONENTS, FAR_EXPONENTS, NEAR_EXPONENTS, FAR_EXPONENTS]
    obs = FixedTimeObserver(params, 4)
    obs.reset(np.zeros((4, 3)))
    dt = 0.01
    obs.update(err, np.zeros((4, 3)), dt)
    for i, exps in enumerate(expected_sets):
        z = (obs.z1[i], obs.z2[i], obs.z3[i])
        for k in range(3):
            want = dt * m[k] * np.sign(err[i]) * np.abs(err[i]) ** exps[k]
            np.testing.assert_allclose(z[k], want, rtol=1e-13, atol=0.0)
    assert NEAR_EXPONENTS == (0.75, 0.5, 0.25)
    assert FAR_EXPONENTS == (1.25, 1.5, 1.75)


def test_ftdo_known_input_enters_z2_only() -> None:
    obs = FixedTimeObserver(FtdoParams(), 1)
    obs.reset(np.zeros((1, 3)), y_dot=np.array([[1.0, 2.0, 3.0]]))
    f = np.array([[0.5, -1.0, 2.0]])
    obs.update(np.zeros((1, 3)), f, 0.1)
    np.testing.assert_allclose(obs.z1, [[0.1, 0.2, 0.3]])
    np.testing.assert_allclose(obs.z2, [[1.05, 1.9, 3.2]])
    np.testing.assert_allclose(obs.z3, 0.0)


def test_ftdo_params_coefficients_and_validation() -> None:
    w1, w2, w3 = 3.5, 3.4, 4.0
    assert FtdoParams(omega=(w1, w2, w3)).coefficients == pytest.approx(
        (w1 + w2 + w3, w1 * w2 + w2 * w3 + w1 * w3, w1 * w2 * w3), rel=1e-15
    )
    # Characteristic polynomial λ³ + m1 λ² + m2 λ + m3 has roots −ω (erratum (15)).
    roots = np.sort(np.roots([1.0, *FtdoParams(omega=(1.0, 2.0, 5.0)).coefficients]).real)
    np.testing.assert_allclose(roots, [-5.0, -2.0, -1.0], rtol=1e-10)
    for bad in [(0.0, 4.0, 4.0), (4.0, -1.0, 4.0), (4.0, 4.0, -1e-9), (4.0, 4.0)]:
        with pytest.raises(ValueError):
            FtdoParams(omega=bad)  # type: ignore[arg-type]
    for bad_threshold in (0.0, -0.5):
        with pytest.raises(ValueError):
            FtdoParams(switch_threshold=bad_threshold)


# ---------------------------------------------------------------------------------------
# 5. Signed powers, smoothed sign, norm clip
# ---------------------------------------------------------------------------------------

EXPONENTS = [0.25, 1.0 / 3.0, 1.0, 5.0 / 3.0]


@pytest.mark.parametrize("a", EXPONENTS)
def test_sig_zero_sign_and_oddness(a: float) -> None:
    assert sig(np.zeros(1), a)[0] == 0.0
    x = np.array([-8.0, -1.0, -1e-12, 0.0, 1e-12, 1.0, 8.0, 1e30])
    y = sig(x, a)
    assert np.all(np.isfinite(y))
    np.testing.assert_array_equal(np.sign(y), np.sign(x))
    np.testing.assert_array_equal(sig(-x, a), -y)
    np.testing.assert_allclose(y[x != 0], np.sign(x[x != 0]) * np.abs(x[x != 0]) ** a)
    np.testing.assert_allclose(sig(np.array([-8.0, 8.0]), 1.0 / 3.0), [-2.0, 2.0])


@pytest.mark.parametrize("a", [0.0, -0.5])
def test_sig_rejects_non_positive_exponent(a: float) -> None:
    with pytest.raises(ValueError):
        sig(np.array([1.0]), a)


def test_abs_pow_smooth_sign_and_zero_inputs() -> None:
    zero = np.zeros(3)
    assert abs_pow(np.zeros(1), 0.0)[0] == 1.0
    np.testing.assert_array_equal(abs_pow(np.array([-2.0, 0.0, 3.0]), 0.0), 1.0)
    np.testing.assert_allclose(abs_pow(np.array([-4.0, 4.0]), 0.5), [2.0, 2.0])
    with pytest.raises(ValueError):
        abs_pow(zero, -0.1)

    x = np.array([-3.0, -1e-9, 0.0, 1e-9, 2.0])
    np.testing.assert_array_equal(smooth_sign(x, 0.0), np.sign(x))
    np.testing.assert_allclose(smooth_sign(x, 0.2), np.tanh(5.0 * x))
    assert smooth_sign(np.zeros(1), 0.05)[0] == 0.0
    with pytest.raises(ValueError):
        smooth_sign(x, -0.1)

    with np.errstate(all="raise"):  # no division by zero or invalid value anywhere
        for a in (*EXPONENTS, 2.0 - 5.0 / 3.0):
            assert np.all(sig(zero, a) == 0.0)
            assert np.all(np.isfinite(abs_pow(zero, a)))
        assert np.all(smooth_sign(zero, 0.0) == 0.0)
        assert np.all(smooth_sign(zero, 0.05) == 0.0)
        assert np.all(clip_norm(np.zeros((2, 3)), 1.0) == 0.0)


def test_clip_norm() -> None:
    rng = np.random.default_rng(7)
    v = rng.normal(size=(200, 3)) * rng.uniform(0.01, 10.0, (200, 1))
    max_norm = 2.0
    out = clip_norm(v, max_norm)
    norms = np.linalg.norm(v, axis=1)
    short = norms <= max_norm
    assert short.any() and (~short).any()
    np.testing.assert_array_equal(out[short], v[short])
    np.testing.assert_allclose(np.linalg.norm(out[~short], axis=1), max_norm, rtol=1e-14)
    # direction kept
    unit = v[~short] / norms[~short, None]
    np.testing.assert_allclose(out[~short], max_norm * unit, rtol=1e-14)


# ---------------------------------------------------------------------------------------
# 6. Fixed-time bound (docs/equations.md §13)
# ---------------------------------------------------------------------------------------


def test_fixed_time_bound_formula() -> None:
    # a=4, b=9, p=1/4, q=3/2, k=1: 1/(4·3/4) + 1/(9·1/2) = 1/3 + 2/9 = 5/9
    assert fixed_time_bound(4.0, 9.0, 0.25, 1.5, 1.0) == pytest.approx(5.0 / 9.0, rel=1e-14)
    # a=4, b=9, p=1, q=4, k=1/2: a^k=2, b^k=3 → 1/(2·1/2) + 1/(3·1) = 4/3
    assert fixed_time_bound(4.0, 9.0, 1.0, 4.0, 0.5) == pytest.approx(4.0 / 3.0, rel=1e-14)
    a, b, p, q, k = 0.7, 2.3, 0.4, 1.9, 1.3
    want = 1.0 / (a**k * (1.0 - p * k)) + 1.0 / (b**k * (q * k - 1.0))
    assert fixed_time_bound(a, b, p, q, k) == pytest.approx(want, rel=1e-14)


@pytest.mark.parametrize(
    "args",
    [
        (1.0, 1.0, 1.0, 2.0, 1.0),  # pk = 1
        (1.0, 1.0, 2.0, 3.0, 0.6),  # pk = 1.2
        (1.0, 1.0, 0.5, 1.0, 1.0),  # qk = 1
        (1.0, 1.0, 0.2, 0.5, 1.0),  # qk < 1
        (0.0, 1.0, 0.5, 2.0, 1.0),
        (1.0, -1.0, 0.5, 2.0, 1.0),
        (1.0, 1.0, 0.0, 2.0, 1.0),
        (1.0, 1.0, 0.5, -2.0, 1.0),
        (1.0, 1.0, 0.5, 2.0, 0.0),
    ],
)
def test_fixed_time_bound_rejects_invalid(args: tuple[float, ...]) -> None:
    with pytest.raises(ValueError):
        fixed_time_bound(*args)


def _lyapunov_rate(
    x: np.ndarray, a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray, k: np.ndarray
) -> np.ndarray:
    """``d(ln V)/dt = −(a V^p + b V^q)^k / V`` at ``x = ln V``."""
    v = np.exp(x)
    out: np.ndarray = -((a * v**p + b * v**q) ** k) / v
    return out


def _settling_times(
    v0: np.ndarray, a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray, k: np.ndarray
) -> np.ndarray:
    """Settling time of ``V̇ = −(a V^p + b V^q)^k`` from each ``V0``, element-wise.

    RK4 on ``x = ln V`` with a per-element step ``dt = h / |ẋ|``, so every step changes
    ln V by about h whatever the (huge or tiny) rate, until ``V < 1e-9``. The time left
    from there to 0 is at most ``V^{1−pk} / (a^k (1 − pk))`` (as ``V̇ <= −(a V^p)^k``) and
    is added, so the result does not undercount near 0 (that remainder is up to ~0.05 s
    for the tight exponents used below).
    """
    h = 2e-3
    x = np.log(v0)
    t = np.zeros_like(x)
    x_end = math.log(1e-9)
    idx = np.arange(x.size)
    while idx.size:
        coef = (a[idx], b[idx], p[idx], q[idx], k[idx])
        xa = x[idx]
        k1 = _lyapunov_rate(xa, *coef)
        dt = h / np.abs(k1)
        k2 = _lyapunov_rate(xa + 0.5 * dt * k1, *coef)
        k3 = _lyapunov_rate(xa + 0.5 * dt * k2, *coef)
        k4 = _lyapunov_rate(xa + dt * k3, *coef)
        x[idx] = xa + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t[idx] += dt
        idx = idx[x[idx] >= x_end]
    out: np.ndarray = t + np.exp(x) ** (1.0 - p * k) / (a**k * (1.0 - p * k))
    return out


def test_fixed_time_bound_holds_for_integrated_lyapunov_function() -> None:
    v0 = np.logspace(-3, 6, 37)
    sets = [
        (1.0, 1.0, 0.5, 1.5, 1.0),  # closed form: T(V0) = 2 atan(√V0), bound 4
        (2.0, 0.5, 0.25, 2.0, 1.0),
        (1.0, 1.0, 0.9, 3.0, 0.8),
        (0.5, 3.0, 0.5, 1.5, 1.5),
        (1.0, 1.0, 7.0 / 9.0, 11.0 / 9.0, 1.0),  # tight exponents near 1
    ]
    cols = [np.repeat(np.array([s[i] for s in sets]), v0.size) for i in range(5)]
    times = _settling_times(np.tile(v0, len(sets)), *cols).reshape(len(sets), v0.size)

    # The integrator itself is right: against the closed form of the first set.
    np.testing.assert_allclose(times[0], 2.0 * np.arctan(np.sqrt(v0)), rtol=0.0, atol=2e-4)

    for row, params in zip(times, sets, strict=True):
        bound = fixed_time_bound(*params)
        assert np.all(row <= bound), (params, row.max(), bound)
        # Larger V0 takes longer (up to the ~1e-5 s jitter of where the last step lands) ...
        assert np.all(np.diff(row) > -1e-4)
        # ... but only boundedly: from V0 = 1e3 up, V̇ <= −(b V^q)^k, so the extra time is
        # at most ∫_{1e3}^∞ dV/(b V^q)^k = 1e3^{1−qk}/(b^k (qk − 1)), whatever V0 (an
        # exponentially stable V̇ = −V would gain ln(1000) ≈ 6.9 s from 1e3 to 1e6).
        _a, b, _p, q, k = params
        tail = 1e3 ** (1.0 - q * k) / (b**k * (q * k - 1.0))
        assert row[-1] - row[v0 == 1e3][0] <= tail + 1e-4


def test_settling_time_is_unbounded_without_the_fixed_time_condition() -> None:
    """Control for the test above: with q·k = 1 (V̇ = −(√V + V)) the same integrator gives
    the closed form T(V0) = 2 ln(1 + √V0), which grows without bound."""
    v0 = np.array([1e2, 1e4, 1e6])
    ones = np.ones(3)
    times = _settling_times(v0, ones, ones, 0.5 * ones, ones, ones)
    np.testing.assert_allclose(times, 2.0 * np.log1p(np.sqrt(v0)), rtol=0.0, atol=2e-4)
    assert times[-1] - times[0] > 9.0


# ---------------------------------------------------------------------------------------
# 7. Graph validation (docs/equations.md §3)
# ---------------------------------------------------------------------------------------


def test_s1_star_graph_is_valid() -> None:
    graph = make_graph(S1_ADJACENCY, S1_LEADER)
    a = np.array(S1_ADJACENCY, dtype=float)
    d = np.diag(a.sum(axis=0))  # d_i = Σ_j a_ji
    np.testing.assert_array_equal(graph.degree, [5, 1, 1, 1, 1, 1])
    np.testing.assert_array_equal(graph.laplacian, d - a)
    np.testing.assert_array_equal(graph.h_matrix, d - a + np.diag(S1_LEADER))
    np.testing.assert_array_equal(graph.gain, [6, 1, 1, 1, 1, 1])
    assert graph.neighbours(0) == [1, 2, 3, 4, 5]
    assert graph.neighbours(3) == [0]
    h = graph.h_matrix
    np.testing.assert_array_equal(h, h.T)
    assert np.linalg.eigvalsh(h).min() > 1e-3
    # Laplacian rows sum to zero; H = L + B adds exactly the leader links on the diagonal.
    np.testing.assert_allclose(graph.laplacian.sum(axis=1), 0.0)


def _with(adjacency: list[list[float]], i: int, j: int, value: float) -> list[list[float]]:
    out = [[float(v) for v in row] for row in adjacency]
    out[i][j] = value
    return out


CHAIN: list[list[float]] = [[0, 1, 0], [1, 0, 1], [0, 1, 0]]


@pytest.mark.parametrize(
    ("adjacency", "leader", "rule"),
    [
        (_with(S1_ADJACENCY, 2, 2, 1), S1_LEADER, "no self-loops"),
        (_with(S1_ADJACENCY, 1, 0, 0), S1_LEADER, "symmetric adjacency"),
        (_with(_with(S1_ADJACENCY, 0, 5, 0), 5, 0, 0), S1_LEADER, "leader spanning tree"),
        (S1_ADJACENCY, [0, 0, 0, 0, 0, 0], "leader spanning tree"),
        (CHAIN, [0, 0, 1], None),  # valid: leader at the end of a chain
        ([[0, 1, 0], [1, 0, 0], [0, 0, 0]], [1, 0, 0], "leader spanning tree"),
        (S1_ADJACENCY, [1, 0, 0, 0, 0], "size mismatch"),
        (S1_ADJACENCY, [1, 0, 0, 0, 0, 0, 0], "size mismatch"),
        (_with(_with(S1_ADJACENCY, 0, 1, 2), 1, 0, 2), S1_LEADER, "0/1 entries"),
        (_with(_with(S1_ADJACENCY, 0, 1, 0.5), 1, 0, 0.5), S1_LEADER, "0/1 entries"),
        (S1_ADJACENCY, [2, 0, 0, 0, 0, 0], "0/1 entries"),
        (S1_ADJACENCY, [1, 0, 0, -1, 0, 0], "0/1 entries"),
        ([[0, 1, 0], [1, 0, 1]], [1, 0], "square adjacency"),
    ],
    ids=[
        "self-loop",
        "asymmetric",
        "disconnected-drone",
        "no-leader-link",
        "chain-ok",
        "island",
        "leader-short",
        "leader-long",
        "entry-2",
        "entry-half",
        "leader-2",
        "leader-negative",
        "non-square",
    ],
)
def test_make_graph_rules(
    adjacency: list[list[float]], leader: list[float], rule: str | None
) -> None:
    if rule is None:
        graph = make_graph(adjacency, leader)
        assert np.linalg.eigvalsh(graph.h_matrix).min() > 0.0
        return
    with pytest.raises(GraphError) as info:
        make_graph(adjacency, leader)
    assert info.value.rule == rule
    assert isinstance(info.value, ValueError)


# ---------------------------------------------------------------------------------------
# 8. Consensus error (docs/equations.md §4)
# ---------------------------------------------------------------------------------------


def _eq7_loop(
    adj: np.ndarray, lead: np.ndarray, eta: np.ndarray, v: np.ndarray, eta_d: np.ndarray
) -> np.ndarray:
    """Eq. (7) as printed (corrected), one drone and one neighbour at a time."""
    n = adj.shape[0]
    e = np.zeros((n, 3))
    for i in range(n):
        for j in range(n):
            e[i] += adj[i, j] * ((eta[i] - v[i]) - (eta[j] - v[j]))
        e[i] += lead[i] * (eta[i] - eta_d - v[i])
    return e


def test_consensus_error_is_zero_in_formation_and_matches_eq7() -> None:
    graph = make_graph(S1_ADJACENCY, S1_LEADER)
    rows = ConsensusRows.of(graph)
    rng = np.random.default_rng(8)
    eta_d = rng.normal(size=3)
    v = rng.normal(size=(6, 3))
    in_formation = eta_d + v
    e = consensus_error(rows, in_formation, v, in_formation, v, eta_d)
    np.testing.assert_allclose(e, 0.0, atol=1e-14)

    eta = rng.normal(size=(6, 3))
    e = consensus_error(rows, eta, v, eta, v, eta_d)
    np.testing.assert_allclose(
        e, _eq7_loop(graph.adjacency, graph.leader, eta, v, eta_d), atol=1e-13
    )
    assert np.abs(e).max() > 0.1
    # Also on the chain graph with the leader at one end (non-star, degrees 1-2-1).
    chain = make_graph(CHAIN, [0, 0, 1])
    e = consensus_error(ConsensusRows.of(chain), eta[:3], v[:3], eta[:3], v[:3], eta_d)
    np.testing.assert_allclose(
        e, _eq7_loop(chain.adjacency, chain.leader, eta[:3], v[:3], eta_d), atol=1e-13
    )


def test_single_drone_rows_equal_all_rows() -> None:
    graph = make_graph(S1_ADJACENCY, S1_LEADER)
    rng = np.random.default_rng(9)
    pos, vel, u = rng.normal(size=(3, 6, 3))
    off, off_acc = rng.normal(size=(2, 6, 3))
    leader, leader_acc = rng.normal(size=(2, 3))
    kt_m = PARAMS.drag_trans_n_s_m / PARAMS.mass_kg
    rows = ConsensusRows.of(graph)
    e_all = consensus_error(rows, pos, off, pos, off, leader)
    l0_all = lambda0(rows, leader_acc, off_acc, vel, u, off_acc, kt_m)
    for i in range(6):
        row = ConsensusRows.of(graph, [i])
        e_i = consensus_error(row, pos[[i]], off[[i]], pos, off, leader)
        l0_i = lambda0(row, leader_acc, off_acc[[i]], vel, u, off_acc, kt_m)
        np.testing.assert_allclose(e_i, e_all[[i]], rtol=1e-14, atol=1e-14)
        np.testing.assert_allclose(l0_i, l0_all[[i]], rtol=1e-14, atol=1e-14)
        # Rows of non-neighbours are ignored: garbage there changes nothing.
        others = [j for j in range(6) if j != i and j not in graph.neighbours(i)]
        junk_pos, junk_vel, junk_u = pos.copy(), vel.copy(), u.copy()
        junk_pos[others] = 1e6
        junk_vel[others] = -1e6
        junk_u[others] = 1e6
        np.testing.assert_array_equal(
            consensus_error(row, pos[[i]], off[[i]], junk_pos, off, leader), e_i
        )
        np.testing.assert_array_equal(
            lambda0(row, leader_acc, off_acc[[i]], junk_vel, junk_u, off_acc, kt_m), l0_i
        )


# ---------------------------------------------------------------------------------------
# 9. FNTSMC cancellation: ṡ equals the reaching law (docs/equations.md §6, §7)
# ---------------------------------------------------------------------------------------

EX = SmcExponents()
R12, R34, R56 = EX.p1 / EX.p2, EX.p3 / EX.p4, EX.p5 / EX.p6


def _s_dot(e: np.ndarray, e_dot: np.ndarray, e_ddot: np.ndarray, gains: SmcGains) -> np.ndarray:
    """``ṡ = ė + k1 r12 |e|^{r12−1} ė + k2 r34 |ė|^{r34−1} ë`` (chain rule of the surface)."""
    out: np.ndarray = (
        e_dot
        + gains.k1 * R12 * np.abs(e) ** (R12 - 1.0) * e_dot
        + gains.k2 * R34 * np.abs(e_dot) ** (R34 - 1.0) * e_ddot
    )
    return out


def _reaching_form(e_dot: np.ndarray, s: np.ndarray, gains: SmcGains) -> np.ndarray:
    """``k2 r34 |ė|^{r34−1} (−k3 sgn_ε(s) − k4 sig^{r56}(s))``."""
    boundary = gains.sign_boundary
    sgn = np.sign(s) if boundary == 0.0 else np.tanh(s / boundary)
    reach = gains.k3 * sgn + gains.k4 * np.sign(s) * np.abs(s) ** R56
    out: np.ndarray = -gains.k2 * R34 * np.abs(e_dot) ** (R34 - 1.0) * reach
    return out


GAIN_SETS = [
    SmcGains.of(
        np.array([0.3, 0.5, 0.8]),
        np.array([1.0, 0.7, 1.3]),
        np.array([2.0, 1.5, 0.5]),
        np.array([2.0, 3.0, 1.0]),
        0.05,
    ),
    SmcGains.of(2.0, 0.05, 1.0, 20.0, 0.0),
]


@pytest.mark.parametrize("gains", GAIN_SETS, ids=["per-axis-tanh", "scalar-sign"])
@pytest.mark.parametrize("with_disturbance", [False, True], ids=["no-dist", "dist=z3"])
def test_translational_fntsmc_gives_reaching_law(gains: SmcGains, with_disturbance: bool) -> None:
    graph = make_graph(S1_ADJACENCY, S1_LEADER)
    rows = ConsensusRows.of(graph)
    rng = np.random.default_rng(10)
    n = 6
    pos, vel = rng.normal(size=(2, n, 3)) * 2.0
    u_prev = rng.normal(size=(n, 3))  # neighbours' last commands, used in Λ_i0
    off, off_vel, off_acc = rng.normal(size=(3, n, 3))
    lead, lead_vel, lead_acc = rng.normal(size=(3, 3))
    delta = rng.normal(size=(n, 3)) if with_disturbance else np.zeros((n, 3))
    kt_m = PARAMS.drag_trans_n_s_m / PARAMS.mass_kg

    e = consensus_error(rows, pos, off, pos, off, lead)
    e_dot = consensus_error(rows, vel, off_vel, vel, off_vel, lead_vel)
    assert np.abs(e).min() > 1e-3 and np.abs(e_dot).min() > 1e-3
    lam0 = lambda0(rows, lead_acc, off_acc, vel, u_prev, off_acc, kt_m)
    terms = TranslationalTerms(gain=rows.gain, lambda0=lam0, vel=vel, drag_over_mass=kt_m)
    z3 = delta  # an exact observer (zero when there is no disturbance)
    u, s = translational_fntsmc(e, e_dot, terms, z3, graph.adjacency @ z3, gains, EX)
    np.testing.assert_allclose(s, sliding_surface(e, e_dot, gains.k1, gains.k2, EX))

    # ë from the second derivative of eq. (7) with the model (5) η̈ = −(k_t/m) η̇ + u + Δ:
    # the drone's own new u, the neighbours' u used in Λ_i0.
    acc_own = -kt_m * vel + u + delta
    acc_neighbours = -kt_m * vel + u_prev + delta
    e_ddot = consensus_error(rows, acc_own, off_acc, acc_neighbours, off_acc, lead_acc)
    np.testing.assert_allclose(
        _s_dot(e, e_dot, e_ddot, gains), _reaching_form(e_dot, s, gains), rtol=1e-9, atol=1e-9
    )


@pytest.mark.parametrize("gains", GAIN_SETS, ids=["per-axis-tanh", "scalar-sign"])
@pytest.mark.parametrize("with_disturbance", [False, True], ids=["no-dist", "dist=z3"])
def test_rotational_fntsmc_gives_reaching_law(gains: SmcGains, with_disturbance: bool) -> None:
    rng = np.random.default_rng(11)
    n = 8
    inertia = PARAMS.inertia
    rho = _random_attitudes(rng, n, tilt=1.0)
    omega = rng.uniform(-2.0, 2.0, (n, 3))
    e_target = rng.choice([-1.0, 1.0], (n, 3)) * rng.uniform(0.05, 0.5, (n, 3))
    rho_d = rho - e_target
    rho_d_dot = rng.uniform(-1.0, 1.0, (n, 3))
    delta_rho = rng.normal(size=(n, 3)) if with_disturbance else np.zeros((n, 3))

    terms = rotational_terms(rho, omega, rho_d, rho_d_dot, inertia, PARAMS.drag_rot_n_m_s)
    np.testing.assert_allclose(terms.e, e_target, atol=1e-12)
    assert np.abs(terms.e_dot).min() > 1e-3
    torque, s = rotational_fntsmc(rho, terms, delta_rho, gains, EX)
    expected = _reaching_form(terms.e_dot, s, gains)

    # (a) Analytic: ë = A_ρ + B_ρ τ + Δ_ρ with B_ρ = W J⁻¹.
    w = euler_rate_matrix(rho)
    e_ddot = terms.a_rho + np.einsum("nij,nj->ni", w, torque / inertia) + delta_rho
    np.testing.assert_allclose(
        _s_dot(terms.e, terms.e_dot, e_ddot, gains), expected, rtol=1e-9, atol=1e-9
    )

    # (b) Independent of A_ρ: fly the plant (eq. 1) for ±h with this torque and a torque
    # disturbance δ_ρ whose image in the error dynamics is Δ_ρ = W J⁻¹ δ_ρ, along
    # ρ_d(t) = ρ_d + ρ̇_d t, and take the central difference of the surface.
    delta_torque = inertia * np.einsum("nij,nj->ni", euler_rate_matrix_inv(rho), delta_rho)
    x0 = hover_state(np.zeros((n, 3)))
    x0[:, RHO], x0[:, OMEGA] = rho, omega
    inputs = _inputs(n, np.full(n, PARAMS.hover_thrust_n), torque, delta_torque)

    def surface_at(t: float) -> np.ndarray:
        x = rk4_step(PARAMS, x0, inputs, t)
        e = x[:, RHO] - (rho_d + rho_d_dot * t)
        e_dot = np.einsum("nij,nj->ni", euler_rate_matrix(x[:, RHO]), x[:, OMEGA]) - rho_d_dot
        return sliding_surface(e, e_dot, gains.k1, gains.k2, EX)

    h = 1e-5
    s_dot_fd = (surface_at(h) - surface_at(-h)) / (2 * h)
    np.testing.assert_allclose(s_dot_fd, expected, rtol=1e-5, atol=1e-5 * np.abs(expected).max())


# ---------------------------------------------------------------------------------------
# 10. Sums of sines
# ---------------------------------------------------------------------------------------


def test_sine_signals_derivatives_match_finite_differences() -> None:
    rng = np.random.default_rng(12)
    m, k = 4, 3
    signals = SineSignals(
        offset=rng.normal(size=(m, 3)),
        amp=rng.normal(size=(m, 3, k)),
        omega_rad_s=rng.uniform(0.1, 3.0, (m, 3, k)),
        phase_rad=rng.uniform(-np.pi, np.pi, (m, 3, k)),
    )
    h = 1e-4
    for t in (0.0, 0.37, 5.0, 12.3):
        pos, vel, acc = signals.evaluate(t)
        np.testing.assert_allclose(pos, signals.position(t), rtol=1e-15, atol=1e-15)
        p_plus, p_minus = signals.position(t + h), signals.position(t - h)
        np.testing.assert_allclose(vel, (p_plus - p_minus) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(acc, (p_plus - 2 * pos + p_minus) / h**2, atol=1e-5)
        v_fd = (signals.evaluate(t + h)[1] - signals.evaluate(t - h)[1]) / (2 * h)
        np.testing.assert_allclose(acc, v_fd, atol=1e-6)

    # The s1 leader x = 5 sin(0.2πt) + 2 at t = 2.5 s: value 7, velocity 0, acc −5(0.2π)².
    leader = SineSignals(
        offset=np.array([[2.0, 0.0, 0.0]]),
        amp=np.array([[[5.0], [0.0], [0.0]]]),
        omega_rad_s=np.full((1, 3, 1), 0.2 * np.pi),
        phase_rad=np.zeros((1, 3, 1)),
    )
    pos, vel, acc = leader.evaluate(2.5)
    np.testing.assert_allclose(
        [pos[0, 0], vel[0, 0], acc[0, 0]], [7.0, 0.0, -5.0 * (0.2 * np.pi) ** 2], atol=1e-12
    )

    stacked = SineSignals.stack([signals, SineSignals.zeros(2), leader])
    assert stacked.count == m + 3
    for part, (lo, hi) in ((signals, (0, m)), (leader, (m + 2, m + 3))):
        for got, want in zip(stacked.evaluate(1.7), part.evaluate(1.7), strict=True):
            np.testing.assert_allclose(got[lo:hi], want, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(stacked.position(1.7)[m : m + 2], 0.0)


def test_component_euler_maps_match_matrix_forms() -> None:
    """The hot-path component forms equal W ω, W⁻¹ v and Ẇ ω built as matrices."""
    from flightapp.model.dynamics import (
        EulerTrig,
        body_rates,
        euler_rate_dot_times,
        euler_rate_matrix,
        euler_rate_matrix_dot,
        euler_rate_matrix_inv,
        euler_rates,
        matvec,
    )

    rng = np.random.default_rng(7)
    rho = rng.uniform(-1.2, 1.2, (200, 3))
    omega = rng.normal(size=(200, 3))
    v = rng.normal(size=(200, 3))
    tr = EulerTrig.of(rho)
    rho_dot = matvec(euler_rate_matrix(rho), omega)
    np.testing.assert_allclose(
        euler_rates(tr, omega), matvec(euler_rate_matrix(rho), omega), atol=1e-12
    )
    np.testing.assert_allclose(body_rates(tr, v), matvec(euler_rate_matrix_inv(rho), v), atol=1e-12)
    np.testing.assert_allclose(
        euler_rate_dot_times(tr, rho_dot, omega),
        matvec(euler_rate_matrix_dot(rho, rho_dot), omega),
        rtol=1e-10,
        atol=1e-10,
    )


@pytest.mark.parametrize("boundary", [math.nan, math.inf, -0.01])
def test_a_sign_boundary_that_is_not_a_width_is_refused(boundary: float) -> None:
    """``NaN < 0`` is false: a NaN boundary used to pass and make every reaching term NaN."""
    with pytest.raises(ValueError, match="sign boundary must be finite and >= 0"):
        SmcGains.of(1.0, 1.0, 1.0, 1.0, boundary)
