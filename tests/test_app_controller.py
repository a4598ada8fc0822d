"""The flight app's per-drone step is the simulator's law, one row at a time."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from comms.payloads import NeighbourState, Status
from flightapp.app.controller import FormationController
from flightapp.app.gains import BudgetedGains
from flightapp.config import ftdo_params, load_scenario, smc_gains
from flightapp.control.consensus import ConsensusRows
from flightapp.control.fntsmc import SmcExponents
from flightapp.control.ftdo import FixedTimeObserver
from flightapp.control.loops import ConsensusSmcLoop, ConstantGains, NeighbourStates
from flightapp.sim.runner import reference_at

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = load_scenario(ROOT / "deploy" / "scenarios" / "p1.yaml")


def test_one_row_per_drone_equals_the_whole_formation() -> None:
    """Equal to rounding: numpy's SIMD kernels for the observer's fractional powers differ
    by an ulp between a (4, 3) and a (1, 3) array; 2 s of flight keep it below 1e-9."""
    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    n, dt = f.graph.size, 0.01
    full = ConsensusSmcLoop(
        ConsensusRows.of(f.graph),
        ConstantGains(smc_gains(c.translational)),
        SmcExponents(),
        FixedTimeObserver(ftdo_params(c.translational_ftdo), n),
        v.drag_trans_n_s_m / v.mass_kg,
        c.accel_limit_m_s2,
    )
    apps = [FormationController(f, d, c, v, policy=None, start_ramp_s=0.0) for d in f.drone_ids]
    rng = np.random.default_rng(3)
    pos = reference_at(SCENARIO, 0.0).offset_pos + [0, 0.2, 1.5] + 0.3 * rng.standard_normal((n, 3))
    vel = 0.2 * rng.standard_normal((n, 3))
    full.reset(pos, vel)
    for i, app in enumerate(apps):
        app.reset(pos[i], vel[i])
    u_prev, z3_prev = np.zeros((n, 3)), np.zeros((n, 3))
    for k in range(200):
        t = k * dt
        ref = reference_at(SCENARIO, t)
        nb = NeighbourStates(
            pos, vel, u_prev, z3_prev, ref.offset_pos, ref.offset_vel, ref.offset_acc
        )
        expected = full.step(pos, vel, nb, ref, dt)
        states = {
            d: NeighbourState(pos[j], vel[j], u_prev[j], z3_prev[j], Status.FLYING, 100.0 + t)
            for j, d in enumerate(f.drone_ids)
        }
        for i, app in enumerate(apps):
            own = {d: s for d, s in states.items() if d != f.drone_ids[i]}
            out = app.step(t, pos[i], vel[i], own, now_s=100.0 + t, dt_s=dt)
            np.testing.assert_allclose(out.u_m_s2, expected.u[i], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(out.e, expected.e[i], rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(out.z3, full.z3[i], rtol=1e-9, atol=1e-9)
            assert out.gain_fallback == "no_policy"
        u_prev, z3_prev = expected.u.copy(), full.z3.copy()
        vel = vel + expected.u * dt
        pos = pos + vel * dt


def test_neighbour_states_are_moved_forward_by_their_age_on_their_reference() -> None:
    """By velocity and the reference acceleration of the neighbour's place (η̈_d + v̈_j at the
    mission time), over the message's age capped at 0.1 s; the neighbour's command and
    disturbance estimate are passed on, not used to predict."""
    from flightapp.app.controller import _warped

    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    app = FormationController(f, 2, c, v, policy=None)  # drone 2 listens to drone 1 only
    assert set(app.listens_to) == {1}
    j = app.listens_to[1]
    u, z3 = np.array([1.0, 0, 0]), np.array([0, 0.5, 0])
    state = NeighbourState(np.array([1.0, 0, 1]), np.array([2.0, 0, 0]), u, z3,
                           Status.FLYING, 10.0)  # fmt: skip
    t_mission = 7.0  # past the start ramp: the reference moves
    _, _, a = _warped(app._signals, t_mission, app.start_ramp_s)
    acc = a[0] + a[1 + j]
    assert np.linalg.norm(acc) > 0.1
    for now, ahead in ((10.05, 0.05), (11.0, 0.1)):  # capped at 0.1 s
        out = app.step(t_mission, np.zeros(3), np.zeros(3), {1: state}, now_s=now, dt_s=0.01)
        assert out.neighbour_age_s == {1: pytest.approx(now - 10.0)}
        np.testing.assert_allclose(
            app._pos[j], state.eta_m + state.eta_dot_m_s * ahead + 0.5 * acc * ahead**2
        )
        np.testing.assert_allclose(app._vel[j], state.eta_dot_m_s + acc * ahead)
        np.testing.assert_array_equal(app._u[j], u)
        np.testing.assert_array_equal(app._z3[j], z3)


class SlowPolicy:
    def __init__(self, seconds: float, value: float) -> None:
        self.seconds, self.value, self.clock = seconds, value, [0.0]

    def gains(self, e, e_dot):
        self.clock[0] += self.seconds
        base = smc_gains(SCENARIO.spec.control.translational)
        return type(base)(base.k1, base.k2, base.k3, self.value, base.sign_boundary)


def test_policy_over_budget_or_non_finite_falls_back_and_counts() -> None:
    constant = smc_gains(SCENARIO.spec.control.translational)
    for seconds, value, reason in (
        (0.006, 3.0, "over_budget"),
        (0.001, float("nan"), "non_finite"),
    ):
        policy = SlowPolicy(seconds, value)
        gains = BudgetedGains(policy, constant, budget_s=0.005, clock=lambda p=policy: p.clock[0])  # type: ignore[arg-type]
        assert gains.gains(np.zeros(3), np.zeros(3)) is constant
        assert gains.counters[reason] == 1 and gains.last_fallback == reason
    ok = SlowPolicy(0.001, 3.0)
    gains = BudgetedGains(ok, constant, budget_s=0.005, clock=lambda: ok.clock[0])  # type: ignore[arg-type]
    assert gains.gains(np.zeros(3), np.zeros(3)).k4 == 3.0 and gains.last_fallback is None


def test_the_shipped_policy_on_a_nan_observation_hands_over_and_counts() -> None:
    """The real network: a NaN error makes it answer its file's fallback row (its own rule),
    and the step flies the scenario's constants, counted as ``non_finite`` in the log's
    counters; the next finite observation flies the policy again."""
    from flightapp.config.policy_file import load_policy
    from flightapp.control.policy import PolicyGainSource

    constant = smc_gains(SCENARIO.spec.control.translational)
    network = load_policy(ROOT / "deploy" / "policies" / "position", loop="position")
    gains = BudgetedGains(  # a clock that stands still: no call is over budget on any load
        PolicyGainSource(network, constant), constant, clock=lambda: 0.0
    )
    e = np.array([0.1, math.nan, 0.0])
    assert gains.gains(e, np.zeros(3)) is constant
    assert gains.counters == {"non_finite": 1} and gains.last_fallback == "non_finite"
    assert network.counters.nan_inputs == 1
    flown = gains.gains(np.array([0.1, 0.0, 0.0]), np.zeros(3))
    assert flown is not constant and gains.last_fallback is None
    assert gains.counters == {"non_finite": 1, "policy": 1}


def test_in_lockstep_an_overrun_is_counted_and_the_policy_flies() -> None:
    """The budget watched, not enforced: the same gains whatever the machine's load."""
    constant = smc_gains(SCENARIO.spec.control.translational)
    slow = SlowPolicy(0.006, 3.0)
    gains = BudgetedGains(
        slow,  # type: ignore[arg-type]
        constant,
        budget_s=0.005,
        clock=lambda: slow.clock[0],
        enforce_budget=False,
    )
    assert gains.gains(np.zeros(3), np.zeros(3)).k4 == 3.0 and gains.last_fallback is None
    assert gains.counters == {"policy": 1, "over_budget_observed": 1}


def test_the_formation_clock_starts_from_rest_and_joins_real_time() -> None:
    from flightapp.app.controller import mission_clock

    assert mission_clock(0.0, 4.0) == (0.0, 0.0, 0.0)
    s, s_dot, s_ddot = mission_clock(2.0, 4.0)
    assert (s, s_dot, s_ddot) == (0.5, 0.5, 0.25)
    s, s_dot, s_ddot = mission_clock(10.0, 4.0)
    assert (s, s_dot, s_ddot) == (8.0, 1.0, 0.0)
    # Continuous in s and ṡ at the end of the ramp.
    a, b = mission_clock(4.0 - 1e-9, 4.0), mission_clock(4.0 + 1e-9, 4.0)
    assert a[0] == pytest.approx(b[0]) and a[1] == pytest.approx(b[1])
    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    app = FormationController(f, 1, c, v, policy=None)
    np.testing.assert_allclose(app.target(0.0), app.target(1e-3), atol=1e-6)  # at rest


def test_a_condition_must_hold_without_a_break() -> None:
    from flightapp.app.flight import Sustained

    s = Sustained(0.5)
    assert s.lasted(True, 10.0) is None
    assert s.lasted(True, 10.4) is None
    assert s.lasted(True, 10.5) == pytest.approx(0.5)
    assert s.lasted(False, 10.6) is None  # a break restarts the count
    assert s.lasted(True, 10.7) is None
    assert s.lasted(True, 11.3) == pytest.approx(0.6)


def test_the_safety_files_tilt_limit_clips_the_attitude_setpoint() -> None:
    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    strict = FormationController(f, 1, c, v, policy=None, tilt_max_rad=np.radians(20.0))
    loose = FormationController(f, 1, c, v, policy=None)
    hard_sideways = np.array([9.0, 0.0, 0.0])
    assert np.abs(strict.attitude_thrust(hard_sideways)[0][:2]).max() == pytest.approx(
        np.radians(20.0)
    )
    assert np.abs(loose.attitude_thrust(hard_sideways)[0][:2]).max() > np.radians(40.0)


def test_the_observer_learns_from_what_was_flown_not_from_what_was_asked() -> None:
    """A drone held still (the safety monitor flies u = 0, and nothing pushes it) while the
    formation asks for a large u: fed the flown u, the observer sees no disturbance; fed
    the asked u, it would invent one of −u and carry it into the resumed formation."""
    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    asked, flown = (FormationController(f, 1, c, v, policy=None) for _ in range(2))
    pos = asked.target(0.0) + np.array([1.0, 0.0, 0.0])  # a metre off its place
    hub = {2: NeighbourState(pos, np.zeros(3), np.zeros(3), np.zeros(3), Status.FLYING, 0.0)}
    for app in (asked, flown):
        app.reset(pos, np.zeros(3))
    for k in range(300):
        t = 0.01 * k
        out = asked.step(t, pos, np.zeros(3), hub, now_s=t, dt_s=0.01)  # observes u
        flown.step(t, pos, np.zeros(3), hub, now_s=t, dt_s=0.01, observe=False)
        z3 = flown.observe(pos, np.zeros(3), np.zeros(3), dt_s=0.01)
    assert np.linalg.norm(out.u_m_s2) > 0.5
    assert np.linalg.norm(z3) < 1e-6
    invented = asked.loop.z3[0]  # ≈ −u, lagging the moving reference a little
    assert np.linalg.norm(invented + out.u_m_s2) < 0.1 * np.linalg.norm(out.u_m_s2)


def test_the_start_blend_leaves_from_its_values_and_arrives_at_rest() -> None:
    """φ starts at 1 with no slope, ψ at 0 with slope 1; both end at 0 with zero slope and
    curvature at the ramp's end and stay there; the derivatives are the shapes'."""
    from flightapp.control.trajectory import start_blend

    ramp, h = 4.0, 1e-6
    assert start_blend(0.0, ramp) == pytest.approx((1.0, 0.0, 0.0, 0.0, 1.0, 0.0))
    assert start_blend(ramp, ramp) == (0.0,) * 6 == start_blend(9.0, ramp)
    assert start_blend(1.0, 0.0) == (0.0,) * 6
    end = start_blend(ramp - 1e-9, ramp)
    assert end == pytest.approx((0.0,) * 6, abs=1e-6)
    for t in np.linspace(0.1, ramp - 0.1, 17):
        b, after, before = start_blend(t, ramp), start_blend(t + h, ramp), start_blend(t - h, ramp)
        for k in (0, 1, 3, 4):  # each value's numerical derivative is the next one
            assert (after[k] - before[k]) / (2 * h) == pytest.approx(b[k + 1], abs=1e-6)


def _p1_hover(app: FormationController, seed: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """p1's drones near their start places (0.3 m off, 0.3 m/s), and what drone
    ``app.drone_id`` hears of its neighbours."""
    f = SCENARIO.formation
    rng = np.random.default_rng(seed)
    places = np.array([f.place(d, 0.0) for d in f.drone_ids])
    pos = places + 0.3 * rng.uniform(-1, 1, places.shape)
    vel = 0.3 * rng.uniform(-1, 1, places.shape)
    z = np.zeros(3)
    heard = {d: NeighbourState(pos[j], vel[j], z, z, Status.FLYING, 100.0)
             for j, d in enumerate(f.drone_ids) if d in app.listens_to}  # fmt: skip
    return pos, vel, heard


def test_a_start_error_is_faded_out_so_the_law_opens_without_a_step() -> None:
    """Drone 1 (p1's hub) starts 0.3 m and 0.3 m/s off its place relative to its
    neighbours: the consensus error its law sees is zero at the first step, grows back to
    the true one as the blend fades, and is the true one once the ramp is over."""
    from flightapp.app.controller import _warped
    from flightapp.control.consensus import consensus_error

    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    app = FormationController(f, 1, c, v, policy=None)
    i = f.index_of(1)
    pos, vel, heard = _p1_hover(app, seed=4)
    app.reset(pos[i], vel[i])
    first = app.step(0.0, pos[i], vel[i], heard, now_s=100.0, dt_s=0.01)
    np.testing.assert_allclose(first.e, 0.0, atol=1e-12)
    np.testing.assert_allclose(first.e_dot, 0.0, atol=1e-12)
    rows = app.loop.rows
    for t, fading in ((1.0, True), (2.5, True), (4.0, False), (7.0, False)):
        out = app.step(t, pos[i], vel[i], heard, now_s=100.0 + t, dt_s=0.01)
        p, _, _ = _warped(app._signals, t, app.start_ramp_s)
        nb_pos = np.array(app._pos)
        true_e = consensus_error(rows, pos[i][None], p[1:][[i]], nb_pos, p[1:], p[0])[0]
        assert bool(np.abs(out.e - true_e).max() > 1e-3) is fading, (t, out.e, true_e)
        if not fading:
            np.testing.assert_allclose(out.e, true_e, rtol=0, atol=1e-12)


def test_the_start_error_is_taken_once_every_neighbour_is_heard() -> None:
    """A first step without a neighbour's state takes no start error (it would count the
    missing neighbour as standing at the origin); the first step that hears them all does."""
    c, v, f = SCENARIO.spec.control, SCENARIO.vehicle, SCENARIO.formation
    app = FormationController(f, 1, c, v, policy=None)
    i = f.index_of(1)
    pos, vel, heard = _p1_hover(app, seed=5)
    app.reset(pos[i], vel[i])
    some = dict(list(heard.items())[:-1])
    early = app.step(0.0, pos[i], vel[i], some, now_s=100.0, dt_s=0.01)
    assert np.abs(early.e).max() > 1e-3  # no blend yet: the raw error
    later = app.step(0.01, pos[i], vel[i], heard, now_s=100.01, dt_s=0.01)
    np.testing.assert_allclose(later.e, 0.0, atol=1e-12)
