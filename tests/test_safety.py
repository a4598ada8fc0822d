"""The geofence and the safety monitor (pure): stop-inside checks, braking, hold, land."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from flightapp.config import ConfigError, load_geofence
from flightapp.safety.geofence import (
    PATH_SAMPLES,
    REACTION_S,
    Fence,
    FenceError,
    braking_accel,
    check_setpoint,
)
from flightapp.safety.monitor import Action, SafetyMonitor

ROOT = Path(__file__).resolve().parents[1]
SAFETY = load_geofence(ROOT / "deploy" / "geofence.yaml")  # ±4 m box, 0..3.5 m, margin 0.3
L_SHAPE = np.array([[0, 0], [4, 0], [4, 1], [1, 1], [1, 4], [0, 4]], dtype=float)


def test_clearance_of_a_box_and_a_non_convex_polygon() -> None:
    box = Fence.box((-4, 4), (-4, 4), floor_m=0.0, ceiling_m=3.5, margin_m=0.3)
    assert box.clearance(np.array([0.0, 0.0, 1.5])) == pytest.approx(1.5)  # floor nearest
    assert box.clearance(np.array([3.5, 0.0, 1.5])) == pytest.approx(0.5)
    assert box.clearance(np.array([4.5, 0.0, 1.5])) == pytest.approx(-0.5)
    assert box.clearance(np.array([0.0, 0.0, 3.6])) == pytest.approx(-0.1)
    ell = Fence(L_SHAPE[::-1], 0.0, 3.0, 0.2)  # clockwise input is accepted
    assert ell.inside(np.array([0.5, 3.0, 1.0]))
    assert not ell.inside(np.array([2.5, 2.5, 1.0]))  # in the notch of the L
    assert ell.clearance(np.array([2.5, 2.5, 1.0])) < 0


@pytest.mark.parametrize(
    ("corners", "floor", "ceiling", "margin", "word"),
    [
        ([[0, 0], [1, 1]], 0.0, 3.0, 0.1, "3"),
        ([[0, 0], [1, 1], [2, 2]], 0.0, 3.0, 0.1, "area"),
        ([[0, 0], [1, 0], [0, 1]], 2.0, 1.0, 0.1, "ceiling"),
        ([[0, 0], [1, 0], [0, 1]], 0.0, 1.0, 0.6, "no room"),
    ],
)
def test_bad_fences(corners: list, floor: float, ceiling: float, margin: float, word: str) -> None:
    with pytest.raises(FenceError, match=word):
        Fence(np.array(corners, dtype=float), floor, ceiling, margin)


def write(tmp_path: Path, **changes: object) -> Path:
    data = yaml.safe_load((ROOT / "deploy" / "geofence.yaml").read_text())
    data.update(changes)
    data = {k: v for k, v in data.items() if v is not None}
    path = tmp_path / "fence.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"box": None}, "one of box or polygon_m"),
        ({"polygon_m": [[0, 0], [1, 0], [0, 1]]}, "one of box or polygon_m"),
        ({"box": {"x_m": [2, 1], "y_m": [0, 1]}}, "box"),
        ({"ceiling_m": -1.0}, "ceiling_m"),
        ({"margin_m": 2.0}, "margin_m: leaves no room between floor_m and ceiling_m"),
        ({"action": "explode"}, "action"),
        ({"limits": {"tilt_max_deg": 95}}, "limits.tilt_max_deg"),
        ({"surprise": 1}, "surprise"),
    ],
)
def test_bad_geofence_files_are_one_line(tmp_path: Path, changes: dict, key: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_geofence(write(tmp_path, **changes))
    message = str(info.value)
    assert "\n" not in message and "fence.yaml" in message and key in message


def test_setpoint_check_looks_at_the_stopping_point() -> None:
    fence, brake = SAFETY.fence, SAFETY.brake_accel_m_s2
    here, still = np.array([3.0, 0.0, 1.5]), np.zeros(3)
    # 3 m/s towards the +x wall 1 m away: 1.5 m to stop at 3 m/s² — refused.
    assert not check_setpoint(fence, here, np.array([3.0, 0, 0]), still, 0.01, brake).ok
    # 1 m/s: 0.17 m to stop, still 0.5 m inside the margin — allowed.
    assert check_setpoint(fence, here, np.array([1.0, 0, 0]), still, 0.01, brake).ok
    # Fast but away from the wall: allowed.
    assert check_setpoint(fence, here, np.array([-3.0, 0, 0]), still, 0.01, brake).ok
    np.testing.assert_allclose(np.linalg.norm(braking_accel(np.array([5.0, 0, 0]), brake)), brake)


def test_the_setpoint_check_equals_the_sampled_braking_path() -> None:
    """The check on floats (ends of the path in a convex fence) gives the least clearance
    of the path sampled at PATH_SAMPLES points, which it falls back to otherwise: in a box,
    a convex hexagon and the non-convex L, inside, near and beyond the walls."""
    hexagon = np.array([[2, 0], [1, 1.7], [-1, 1.7], [-2, 0], [-1, -1.7], [1, -1.7]], float)
    fences = [SAFETY.fence, Fence(hexagon, 0.0, 3.0, 0.2), Fence(L_SHAPE - 1.0, 0.0, 3.0, 0.2)]
    rng = np.random.default_rng(3)
    floats = 0
    for fence in fences:
        for _ in range(400):
            pos = np.append(rng.uniform(-4.5, 4.5, 2), rng.uniform(-0.2, 3.7))
            vel, u = rng.normal(0.0, 2.0, 3), rng.normal(0.0, 3.0, 3)
            got = check_setpoint(fence, pos, vel, u, 0.01, 3.0)
            stop = pos + vel * 0.01 + 0.5 * u * 0.01**2 + (vel + u * 0.01) * REACTION_S
            stop = stop + (vel + u * 0.01) * np.linalg.norm(vel + u * 0.01) / 6.0
            path = pos + np.linspace(0.0, 1.0, PATH_SAMPLES)[:, None] * (stop - pos)
            sampled = float(fence.clearances(path).min())
            np.testing.assert_allclose(got.stop_point_m, stop, rtol=0, atol=1e-12)
            assert got.clearance_m == pytest.approx(sampled, abs=1e-12)
            assert got.ok == (sampled >= fence.margin_m)
            floats += fence.convex_clearance(*pos.tolist()) is not None
    assert floats > 300  # the float path was taken (only the convex fences have it)
    assert Fence(L_SHAPE, 0.0, 3.0, 0.2).convex_clearance(0.5, 0.5, 1.0) is None


def fly_point_mass(monitor: SafetyMonitor, u_cmd, seconds: float, causes=lambda t: []):
    """A point mass flying whatever the monitor lets through (hold = PD on the hold point)."""
    pos, vel, dt = np.array([0.0, 0.0, 1.5]), np.zeros(3), monitor.dt_s
    worst, actions = np.inf, []
    for k in range(int(seconds / dt)):
        t = k * dt
        d = monitor.step(t, pos, vel, u_cmd(pos, vel), 0.01, causes(t))
        u = d.u_m_s2
        if d.action is Action.HOLD:
            u = 4.0 * (d.hold_point_m - pos) - 3.0 * vel
        if d.action is Action.LAND:
            u = np.array([0.0, 0.0, -0.5]) - vel
        vel = vel + u * dt
        pos = pos + vel * dt
        if pos[2] < 0.0:  # the floor
            pos[2], vel[2] = 0.0, 0.0
        worst = min(worst, SAFETY.fence.clearance(pos))
        actions.append(d.action)
    return pos, vel, worst, actions


def test_a_setpoint_that_would_leave_the_fence_brakes_and_holds_inside() -> None:
    monitor = SafetyMonitor(SAFETY)
    # A runaway controller: full 2 g towards +x, forever.
    pos, vel, worst, actions = fly_point_mass(monitor, lambda p, v: np.array([19.6, 0, 0]), 6.0)
    assert worst >= 0.0  # never outside; the margin absorbs the one-period lag
    assert Action.BRAKE in actions and actions[-1] is Action.HOLD
    assert np.linalg.norm(vel) < 0.05 and pos[0] < 4.0
    assert [e.kind for e in monitor.events][:2] == ["fence", "fence"]


def test_fence_action_land() -> None:
    monitor = SafetyMonitor(replace(SAFETY, action="land"))
    _, _, worst, actions = fly_point_mass(monitor, lambda p, v: np.array([0, 19.6, 0]), 6.0)
    assert worst >= 0.0 and actions[-1] is Action.LAND


def test_envelope_clips_acceleration_and_speed() -> None:
    monitor = SafetyMonitor(SAFETY)
    level = np.array([0.0, 0.0, 1.5])
    d = monitor.step(0.0, level, np.zeros(3), np.array([30.0, 0, 0]), 0.0, [])
    assert d.action is Action.FLY and np.linalg.norm(d.u_m_s2) == pytest.approx(19.6)
    fast = np.array([-3.5, 0.0, 0.0])
    d = monitor.step(0.0, np.array([3.0, 0, 1.5]), fast, np.array([-2.0, 1.0, 0]), 0.0, [])
    np.testing.assert_allclose(d.u_m_s2, [0.0, 1.0, 0.0])  # no more speed along v


def test_mocap_loss_lands_and_stays_landed() -> None:
    monitor = SafetyMonitor(SAFETY)
    pos, vel, u = np.array([0.0, 0, 1.5]), np.zeros(3), np.zeros(3)
    assert monitor.step(0.0, pos, vel, u, 0.2, []).action is Action.FLY
    assert monitor.step(0.01, pos, vel, u, 0.6, []).action is Action.LAND
    assert monitor.step(0.02, pos, vel, u, 0.0, []).action is Action.LAND  # latched
    assert monitor.events[0].kind == "mocap_lost"


def test_stale_neighbour_holds_then_resumes_or_lands() -> None:
    monitor = SafetyMonitor(SAFETY)
    gone = lambda t: ["2"] if 1.0 <= t < 2.0 else []  # noqa: E731
    _, _, _, actions = fly_point_mass(monitor, lambda p, v: np.array([0.5, 0, 0]), 3.0, gone)
    assert actions[int(0.5 / 0.01)] is Action.FLY
    assert actions[int(1.9 / 0.01)] is Action.HOLD
    assert actions[-1] is Action.FLY  # it came back: the formation resumes
    kinds = [e.kind for e in monitor.events]
    assert kinds == ["neighbour_stale", "neighbour_stale", "neighbour_back"]

    monitor = SafetyMonitor(SAFETY)
    never = lambda t: ["2"] if t >= 1.0 else []  # noqa: E731
    _, _, _, actions = fly_point_mass(monitor, lambda p, v: np.zeros(3), 8.0, never)
    assert actions[int(5.5 / 0.01)] is Action.HOLD and actions[-1] is Action.LAND
    assert monitor.events[-1].kind == "neighbour_gone"


def test_a_slow_drone_at_the_fence_brakes_and_holds_in_one_period_and_says_both() -> None:
    """Creeping up to the ceiling margin (3.2 m) at 0.1 m/s: the setpoint fails the stop
    check, and the drone is already slow enough to hold. Each event names its own action."""
    monitor = SafetyMonitor(SAFETY)
    d = monitor.step(0.0, np.array([0.0, 0.0, 3.19]), np.array([0, 0, 0.1]),
                     np.array([0.0, 0.0, 1.0]), 0.0, [])  # fmt: skip
    assert d.action is Action.HOLD
    assert [(e.kind, e.action) for e in d.events] == [
        ("fence", Action.BRAKE),
        ("fence", Action.HOLD),
    ]
