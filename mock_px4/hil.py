"""PX4's simulator interface as data: what flows between the world and a vehicle's firmware.

A flight controller in hardware-in-the-loop (or PX4 SITL) exchanges three things with its
simulator over MAVLink, and the mock's world and firmware exchange the same three in
process, so that putting the seam on the wire (``docs/hardware.md``) changes no model:

- **sensors**, world → firmware: :class:`HilSensor`, the fields of HIL_SENSOR (#107) in
  PX4's units and frames: specific force (m/s²) and body rates (rad/s) in the body FRD
  frame (level at rest, ``acc_frd[2]`` ≈ −9.81), the magnetic field in gauss (body FRD),
  static pressure in hPa, the pressure altitude in m, the temperature in °C, and the
  ``fields_updated`` mask of what the sample carries;
- **ground truth**, world → whoever checks: the world's (N, 12) state
  (``mock_px4.world.World.x``), the content of HIL_STATE_QUATERNION (#115);
- **motor commands**, firmware → world: one normalised command in [0, 1] per motor in
  PX4's quad-X order (``World.commands``), HIL_ACTUATOR_CONTROLS (#93) ``controls[0:4]``.

On the wire to PX4 SITL (``mock-px4 --hil-sitl``) the same three are MAVLink frames:
:mod:`mock_px4.hil_link` encodes and checks them, :mod:`mock_px4.hil_server` serves them.
"""

from __future__ import annotations

from dataclasses import dataclass

# HIL_SENSOR's fields_updated bits (MAVLink HIL_SENSOR_UPDATED_FLAGS).
ACCEL = 0x007
GYRO = 0x038
MAG = 0x1C0
ABS_PRESSURE = 0x200
PRESSURE_ALT = 0x800
TEMPERATURE = 0x1000
BARO = ABS_PRESSURE | PRESSURE_ALT | TEMPERATURE  # PX4 updates its baro only with all three
EVERY_SENSOR = ACCEL | GYRO | MAG | BARO  # 0x1BFF, jMAVSim's mask: no differential pressure

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class HilSensor:
    """One HIL_SENSOR's worth of one vehicle's sensors at ``time_usec`` (mock time)."""

    time_usec: int
    acc_frd_m_s2: Vec3
    gyro_frd_rad_s: Vec3
    mag_frd_gauss: Vec3
    abs_pressure_hpa: float
    pressure_alt_m: float
    temperature_c: float
    fields_updated: int = EVERY_SENSOR

    @property
    def t_s(self) -> float:
        return self.time_usec * 1e-6
