"""HIL_GPS (#113) from the world to PX4 SITL, only for a scenario with a ``hil_gps`` section
(issue 14): its rate on the 4 ms steps, every field in the units PX4's simulator module
reads, and a bad section as one line naming the key. Indoors (no section) there is none:
the mocap feeds PX4 vision instead (``docs/hil.md``, ``EKF2_GPS_CTRL`` 0)."""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from flightapp.config import ConfigError, load_scenario
from flightapp.config.schema import HilGps
from mock_px4 import cli
from mock_px4.hil_link import (
    COG_UNKNOWN,
    GPS_EPOCH_USEC,
    HOME_LAT_DEG,
    HOME_LON_DEG,
    FrameReader,
    HilEncoder,
)
from mock_px4.hil_server import HilLink, HilWorld
from mock_px4.sensors import HOME_ALT_AMSL_M
from tests.px4_sitl_standin import Px4SitlStandin
from tests.test_hil_conformance import HOST, WAIT_S, calm_scenario, world
from tests.test_hil_world import FakeTransport

ROOT = Path(__file__).resolve().parents[1]
S1 = ROOT / "deploy" / "scenarios" / "s1.yaml"
GPS_ID = 113


def scenario(tmp_path: Path, hil_gps: Any = None) -> Path:
    """s1 with its files made absolute, and ``hil_gps`` when given."""
    data = yaml.safe_load(S1.read_text(encoding="utf-8"))
    for key in ("graph", "vehicle"):
        data[key] = str((S1.parent / data[key]).resolve())
    if hil_gps is not None:
        data["hil_gps"] = hil_gps
    path = tmp_path / "gps.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def linked(path: Path, n: int = 1) -> tuple[HilWorld, list[HilLink], list[FakeTransport]]:
    args = cli.build_parser().parse_args(["--hil-sitl", "--ids", f"1-{n}", "--scenario", str(path)])
    world, links = cli.build_hil(args)
    transports = [FakeTransport() for _ in links]
    for link, transport in zip(links, transports, strict=True):
        assert link.accept() is link
        link.connection_made(transport)
    return world, links, transports


def frames(transport: FakeTransport) -> list[Any]:
    reader = FrameReader()
    got = reader.feed(bytes(transport.out))
    assert not reader.counters
    return got


def metres_per_degree_series(lat_deg: float) -> tuple[float, float]:
    """The usual series for WGS 84 (an independent check of the encoder's radii)."""
    phi = math.radians(lat_deg)
    per_lat = 111132.92 - 559.82 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    per_lon = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi) + 0.118 * math.cos(5 * phi)
    return per_lat, per_lon


def test_without_the_section_there_is_no_hil_gps() -> None:
    world, (link,), (transport,) = linked(S1)
    assert link.gps is None
    for _ in range(500):
        world.step()
    got = frames(transport)
    assert not [m for m in got if m.get_msgId() == GPS_ID]
    assert sum(m.get_msgId() == 107 for m in got) == 500


@pytest.mark.parametrize(
    ("rate_hz", "steps", "count"),
    [(5.0, 500, 10), (50.0, 250, 50), (1.0, 750, 3), (3.0, 750, 9), (7.0, 250, 7)],
)
def test_the_rate_over_n_steps_each_after_its_sensor(
    tmp_path: Path, rate_hz: float, steps: int, count: int
) -> None:
    world, links, transports = linked(scenario(tmp_path, {"rate_hz": rate_hz}), n=2)
    for _ in range(steps):
        world.step()
    period_us = 1e6 / rate_hz
    for link, transport in zip(links, transports, strict=True):
        got = frames(transport)
        gps = [(i, m) for i, m in enumerate(got) if m.get_msgId() == GPS_ID]
        assert len(gps) == count
        for k, (i, m) in enumerate(gps, start=1):
            sensor = got[i - 1]
            assert sensor.get_msgId() == 107  # right after the step's HIL_SENSOR
            assert m.time_usec == GPS_EPOCH_USEC + sensor.time_usec
            assert abs(sensor.time_usec - k * period_us) <= 2000  # the step nearest its due
            assert m.get_srcSystem() == link.system_id


def test_every_field_is_in_px4s_units(tmp_path: Path) -> None:
    path = scenario(tmp_path, {"rate_hz": 50.0, "eph_m": 0.25, "epv_m": 1.5, "satellites": 12})
    world, (link,), (transport,) = linked(path)
    east, north, up = 30.0, -40.0, 2.5
    v_e, v_n, v_u = 1.0, -1.0, 0.5
    world.physics.world.x[0, 0:6] = [east, north, up, v_e, v_n, v_u]
    link.send_step(20_000)  # due at 50 Hz; the state as set, no physics step between
    (msg,) = [m for m in frames(transport) if m.get_msgId() == GPS_ID]
    per_lat, per_lon = metres_per_degree_series(HOME_LAT_DEG)
    assert msg.time_usec == GPS_EPOCH_USEC + 20_000
    assert msg.fix_type == 3 and msg.id == 0 and msg.satellites_visible == 12
    assert msg.lat == pytest.approx((HOME_LAT_DEG + north / per_lat) * 1e7, abs=1)
    assert msg.lon == pytest.approx((HOME_LON_DEG + east / per_lon) * 1e7, abs=1)
    assert msg.alt == round((HOME_ALT_AMSL_M + up) * 1000)  # mm above sea level
    assert (msg.eph, msg.epv) == (25, 150)  # cm of accuracy, not DOP
    assert (msg.vn, msg.ve, msg.vd) == (-100, 100, -50)  # cm/s NED
    assert msg.vel == round(math.hypot(1.0, 1.0) * 100)  # ground speed, cm/s
    assert msg.cog == 13500  # south-east: 135°, cdeg


@pytest.mark.parametrize(
    ("v_e", "v_n", "cog"),
    [
        (0.0, 2.0, 0),
        (2.0, 0.0, 9000),
        (0.0, -2.0, 18000),
        (-2.0, 0.0, 27000),
        (-1e-3, 2.0, 35997),  # 359.97°
        (-1e-5, 2.0, 0),  # 359.9997° rounds to 36000: wraps to 0, never 36000
        (0.05, 0.05, COG_UNKNOWN),  # 0.07 m/s: the course is unknown
        (0.0, 0.0, COG_UNKNOWN),
    ],
)
def test_course_over_ground(v_e: float, v_n: float, cog: int) -> None:
    x = np.zeros(12)
    x[3:5] = [v_e, v_n]
    (msg,) = FrameReader().feed(HilEncoder(1).gps(4000, x, 0.3, 0.4, 10))
    assert msg.cog == cog
    assert msg.vel == round(math.hypot(v_e, v_n) * 100)


def test_the_offset_at_home_and_a_known_offset_in_metres() -> None:
    reader, encoder = FrameReader(), HilEncoder(1)
    (home,) = reader.feed(encoder.gps(4000, np.zeros(12), 0.3, 0.4, 10))
    assert (home.lat, home.lon) == (round(HOME_LAT_DEG * 1e7), round(HOME_LON_DEG * 1e7))
    assert home.alt == 488_000
    x = np.zeros(12)
    x[0:2] = [100.0, 100.0]  # 100 m east, 100 m north
    (msg,) = reader.feed(encoder.gps(4000, x, 0.3, 0.4, 10, home_alt_amsl_m=400.0))
    # At 47.4° N a degree of latitude is about 111.18 km and of longitude about 75.49 km.
    assert (msg.lat - home.lat) * 1e-7 * 111_180 == pytest.approx(100.0, abs=0.05)
    assert (msg.lon - home.lon) * 1e-7 * 75_490 == pytest.approx(100.0, abs=0.05)
    assert msg.alt == 400_000


def test_time_usec_is_monotonic_unix_microseconds(tmp_path: Path) -> None:
    world, _, (transport,) = linked(scenario(tmp_path, {"rate_hz": 10.0}))
    for _ in range(250):
        world.step()
    times = [m.time_usec for m in frames(transport) if m.get_msgId() == GPS_ID]
    assert len(times) == 10
    assert all(b - a == 100_000 for a, b in itertools.pairwise(times))
    assert times[0] > 1_700_000_000 * 10**6  # UNIX µs (PX4 copies it to time_utc_usec)
    assert times[-1] == GPS_EPOCH_USEC + 1_000_000


def test_the_defaults_of_a_bare_section(tmp_path: Path) -> None:
    spec = load_scenario(scenario(tmp_path, {})).spec
    assert spec.hil_gps == HilGps(rate_hz=5.0, eph_m=0.3, epv_m=0.4, satellites=10)
    assert load_scenario(S1).spec.hil_gps is None


@pytest.mark.parametrize(
    ("section", "key", "words"),
    [
        ({"rate_hz": 0.5}, "hil_gps.rate_hz", ("greater than or equal to 1",)),
        ({"rate_hz": 51.0}, "hil_gps.rate_hz", ("less than or equal to 50",)),
        ({"rate_hz": ".nan"}, "hil_gps.rate_hz", ()),
        ({"eph_m": 0.0}, "hil_gps.eph_m", ("greater than or equal to 0.01",)),
        ({"epv_m": 101.0}, "hil_gps.epv_m", ("less than or equal to 100",)),
        ({"satellites": 51}, "hil_gps.satellites", ("less than or equal to 50",)),
        ({"satellites": -1}, "hil_gps.satellites", ("greater than or equal to 0",)),
        ({"rate": 5.0}, "hil_gps.rate", ()),
        ([5.0], "hil_gps", ()),
    ],
)
def test_a_bad_section_is_one_line_naming_the_key(
    tmp_path: Path, section: Any, key: str, words: tuple[str, ...]
) -> None:
    if section == {"rate_hz": ".nan"}:
        section = {"rate_hz": math.nan}
    path = scenario(tmp_path, section)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    assert info.value.key == key, message
    for word in words:
        assert word in message, message


def test_the_record_checks_its_bounds_in_code_too() -> None:
    for kwargs, key in (({"rate_hz": 60.0}, "rate_hz"), ({"eph_m": 0.0}, "eph_m"),
                        ({"satellites": 99}, "satellites")):  # fmt: skip
        with pytest.raises(ValueError, match=r"must be in") as info:
            HilGps(**kwargs)
        assert getattr(info.value, "key", None) == key


# --- over TCP, to the PX4 SITL stand-in (a world process) --------------------------------


def test_the_standin_reads_hil_gps_after_its_tick_strictly(tmp_path: Path) -> None:
    spec = yaml.safe_load(calm_scenario(tmp_path).read_text(encoding="utf-8"))
    spec["hil_gps"] = {"rate_hz": 10.0, "eph_m": 0.5, "epv_m": 0.8, "satellites": 14}
    path = tmp_path / "calm_gps.yaml"
    path.write_text(yaml.safe_dump(spec), encoding="utf-8")
    standin = Px4SitlStandin(1, boot_ticks=10, state_interval_us=None)
    with world(tmp_path, "1", "--scenario", str(path)) as w:
        try:
            standin.connect(HOST, w.port, WAIT_S)
            standin.boot(WAIT_S)
            standin.fly(250, [0.0] * 4, armed=False, timeout_s=WAIT_S)
        finally:
            standin.close()
    rec = standin.record
    assert rec.gps and rec.others["HIL_GPS"] == len(rec.gps)
    assert not rec.rejections, rec.rejections
    ticks = {k: s.time_usec for k, s in enumerate(rec.ticks)}
    for g in rec.gps:
        assert g.problems == ()
        assert g.time_utc_usec == GPS_EPOCH_USEC + ticks[g.after_tick]  # after its tick
        assert ticks[g.after_tick] % 100_000 == 0  # 10 Hz: every 25th step
        assert (g.eph_m, g.epv_m, g.satellites) == (0.5, 0.8, 14)
        assert abs(g.lat_deg - HOME_LAT_DEG) < 1e-3 and abs(g.lon_deg - HOME_LON_DEG) < 1e-3
        assert g.alt_m == pytest.approx(HOME_ALT_AMSL_M, abs=20.0)
        assert g.cog_deg is None and g.vel_m_s == 0.0  # disarmed, at rest
    assert len(rec.gps) == ticks[len(rec.ticks) - 1] // 100_000
