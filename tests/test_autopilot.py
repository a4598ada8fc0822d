"""The mock's PX4-like commander, driven by a fake clock (no sockets)."""

from __future__ import annotations

import numpy as np
import pytest

from mock_px4.autopilot import (
    FlightLogic,
    GuidanceKind,
    LandedState,
    MavResult,
    Mode,
    OffboardSetpoint,
)

ZERO = np.zeros(3)


def _vision(fl: FlightLogic, t0: float, t1: float, dt: float = 0.02) -> None:
    for t in np.arange(t0, t1, dt):
        fl.vision_received(float(t))


def _airborne(alt: float = 1.5) -> FlightLogic:
    """Armed, taken off and loitering at ``alt`` with vision flowing up to t = 10 s."""
    fl = FlightLogic()
    _vision(fl, 0.0, 10.0)
    assert fl.command_arm(1.0, True) is MavResult.ACCEPTED
    assert fl.command_takeoff(1.1, ZERO, alt) is MavResult.ACCEPTED
    fl.update(5.0, np.array([0.0, 0.0, alt]), ZERO)
    assert fl.mode is Mode.AUTO_LOITER and fl.landed == LandedState.IN_AIR
    return fl


def _stream(fl: FlightLogic, t0: float, t1: float) -> None:
    for t in np.arange(t0, t1, 0.05):
        fl.offboard_setpoint(OffboardSetpoint(float(t), GuidanceKind.ATTITUDE, np.zeros(3), 0.5))


def test_custom_mode_encoding_matches_px4() -> None:
    assert Mode.OFFBOARD.custom_mode == 6 << 16
    assert Mode.AUTO_LAND.custom_mode == (4 << 16) | (6 << 24)
    assert Mode.from_numbers(4, 3) is Mode.AUTO_LOITER
    assert Mode.from_numbers(6, 0) is Mode.OFFBOARD
    assert Mode.from_numbers(9, 0) is None


def test_arming_needs_a_local_position() -> None:
    fl = FlightLogic()
    assert fl.command_arm(0.0, True) is MavResult.DENIED and not fl.armed
    fl.vision_received(1.0)
    assert fl.command_arm(1.2, True) is MavResult.ACCEPTED and fl.armed
    assert fl.command_arm(1.3, True) is MavResult.ACCEPTED  # already armed: idempotent


def test_vision_fusion_off_means_no_position() -> None:
    fl = FlightLogic()
    assert fl.set_param("EKF2_EV_CTRL", 0.0)
    fl.vision_received(1.0)
    assert not fl.position_valid(1.0)
    assert fl.command_arm(1.0, True) is MavResult.DENIED


def test_takeoff_then_loiter_then_land_and_auto_disarm() -> None:
    fl = _airborne(1.5)
    assert fl.guidance(5.0).kind is GuidanceKind.HOLD
    assert fl.command_land(6.0, np.array([0.0, 0.0, 1.5])) is MavResult.ACCEPTED
    assert fl.guidance(6.0).kind is GuidanceKind.LAND
    fl.update(7.0, np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, -0.7]))
    assert fl.landed == LandedState.LANDING
    fl.update(8.0, np.array([0.0, 0.0, 0.01]), ZERO)
    fl.update(8.4, np.array([0.0, 0.0, 0.01]), ZERO)
    assert fl.landed == LandedState.ON_GROUND and fl.armed
    fl.update(10.5, np.array([0.0, 0.0, 0.01]), ZERO)
    assert not fl.armed  # COM_DISARM_LAND = 2 s
    assert fl.guidance(10.5).kind is GuidanceKind.MOTORS_OFF


def test_preflight_auto_disarm() -> None:
    fl = FlightLogic()
    _vision(fl, 0.0, 20.0)
    fl.command_arm(1.0, True)
    fl.update(10.9, ZERO, ZERO)
    assert fl.armed
    fl.update(11.1, ZERO, ZERO)
    assert not fl.armed  # COM_DISARM_PRFLT = 10 s


def test_disarm_in_flight_is_refused_unless_forced() -> None:
    fl = _airborne()
    assert fl.command_arm(6.0, False) is MavResult.DENIED and fl.armed
    assert fl.command_arm(6.0, False, force=True) is MavResult.ACCEPTED and not fl.armed


def test_offboard_needs_a_setpoint_stream() -> None:
    fl = _airborne()
    assert fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO) is MavResult.DENIED
    _stream(fl, 5.5, 6.0)
    assert fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO) is MavResult.ACCEPTED
    g = fl.guidance(6.0)
    assert g.kind is GuidanceKind.ATTITUDE and g.thrust_frac == 0.5


@pytest.mark.parametrize(
    ("action", "mode", "armed"),
    [
        (0, Mode.AUTO_LOITER, True),
        (5, Mode.AUTO_LOITER, True),
        (4, Mode.AUTO_LAND, True),
        (3, Mode.AUTO_LAND, True),
        (7, None, False),
        (6, None, False),
    ],
)
def test_offboard_loss_applies_com_obl_rc_act(action: int, mode: Mode | None, armed: bool) -> None:
    fl = _airborne()
    fl.set_param("COM_OBL_RC_ACT", float(action))
    _stream(fl, 5.5, 6.0)
    fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO)
    pos = np.array([0.3, 0.0, 1.5])
    fl.update(6.5, pos, ZERO)
    assert fl.mode is Mode.OFFBOARD  # 0.55 s since the last setpoint < COM_OF_LOSS_T
    fl.update(7.1, pos, ZERO)
    assert fl.armed is armed
    if mode is not None:
        assert fl.mode is mode
    assert any("offboard signal lost" in e.text for e in fl.events)


@pytest.mark.parametrize(
    ("action", "mode"), [(2, Mode.AUTO_LOITER), (5, Mode.AUTO_LAND), (1, Mode.OFFBOARD)]
)
def test_geofence_breach_applies_gf_action(action: int, mode: Mode) -> None:
    fl = _airborne()
    fl.set_param("GF_MAX_HOR_DIST", 2.0)
    fl.set_param("GF_ACTION", float(action))
    _stream(fl, 5.5, 9.0)
    fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO)
    fl.update(8.0, np.array([1.5, 1.5, 1.5]), ZERO)  # 2.12 m from home
    assert fl.mode is mode and fl.fence_breached
    assert any("geofence" in e.text for e in fl.events)


def test_vertical_fence() -> None:
    fl = _airborne()
    fl.set_param("GF_MAX_VER_DIST", 2.0)
    fl.set_param("GF_ACTION", 5.0)
    fl.update(6.0, np.array([0.0, 0.0, 2.2]), ZERO)
    assert fl.mode is Mode.AUTO_LAND


def test_vision_loss_in_flight_lands_without_position() -> None:
    fl = _airborne()  # vision stops at t = 10 s
    fl.update(11.0, np.array([0.0, 0.0, 1.5]), ZERO)
    assert fl.mode is Mode.AUTO_LOITER  # within POSITION_VALID_S + COM_POS_FS_DELAY
    fl.update(11.6, np.array([0.0, 0.0, 1.5]), ZERO)
    assert fl.mode is Mode.AUTO_LAND and fl.position_lost
    assert fl.guidance(11.6).kind is GuidanceKind.DESCEND
    fl.update(14.0, np.array([0.0, 0.0, 0.01]), ZERO)
    fl.update(14.4, np.array([0.0, 0.0, 0.01]), ZERO)
    assert fl.landed == LandedState.ON_GROUND


def test_vision_loss_in_offboard_attitude_flies_on_until_offboard_ends() -> None:
    """PX4 asks no local position of OFFBOARD on attitude setpoints: the failsafe comes once
    the vehicle leaves it, and at once, the delay having long run out."""
    fl = _airborne()  # vision stops at t = 10 s
    _stream(fl, 5.5, 14.0)
    assert fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO) is MavResult.ACCEPTED
    fl.update(13.9, np.array([0.0, 0.0, 1.5]), ZERO)
    assert fl.mode is Mode.OFFBOARD and not fl.position_lost
    assert not fl.position_valid(13.9)  # what PX4 reports: no local position
    assert fl.guidance(13.9).kind is GuidanceKind.ATTITUDE
    assert fl.command_set_mode(13.95, Mode.AUTO_LOITER, ZERO) is MavResult.DENIED
    fl.command_land(13.95, np.array([0.0, 0.0, 1.5]))
    fl.update(14.0, np.array([0.0, 0.0, 1.5]), ZERO)
    assert fl.position_lost and fl.guidance(14.0).kind is GuidanceKind.DESCEND
    assert any("no local position" in e.text for e in fl.events)


def test_vision_loss_in_offboard_position_lands() -> None:
    fl = _airborne()
    for t in np.arange(5.5, 14.0, 0.05):
        fl.offboard_setpoint(OffboardSetpoint(float(t), GuidanceKind.POSITION, pos=ZERO, vel=ZERO))
    assert fl.command_set_mode(6.0, Mode.OFFBOARD, ZERO) is MavResult.ACCEPTED
    fl.update(11.6, np.array([0.0, 0.0, 1.5]), ZERO)
    assert fl.mode is Mode.AUTO_LAND and fl.position_lost


def test_parameters_are_range_checked() -> None:
    fl = FlightLogic()
    assert fl.set_param("COM_OF_LOSS_T", 2.0) and fl.params["COM_OF_LOSS_T"] == 2.0
    assert not fl.set_param("COM_OF_LOSS_T", -1.0)
    assert not fl.set_param("COM_OF_LOSS_T", float("nan"))
    assert not fl.set_param("NOT_A_PARAM", 1.0)
    assert fl.params["COM_OF_LOSS_T"] == 2.0


def test_unknown_mode_is_unsupported() -> None:
    fl = _airborne()
    assert fl.command_set_mode(6.0, None, ZERO) is MavResult.UNSUPPORTED
