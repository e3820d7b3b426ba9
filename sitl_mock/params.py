"""Build-time parameters of one mock vehicle (flight, power, maintenance, scheduled faults) and its spec.

Leaf module: imports only battery, faults and mav, so that every other vehicle module can import it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sitl_mock.battery import BatteryParams
from sitl_mock.faults import Fault, RandomFaultRates
from sitl_mock.mav import parse_mode


@dataclass(frozen=True)
class FlightParams:
    """Kinematics and autopilot behaviour (ArduCopter defaults where one exists)."""

    cruise_speed: float = 10.0  # m/s horizontal (WPNAV_SPEED 1000)
    climb_rate: float = 2.5  # m/s (WPNAV_SPEED_UP 250)
    descent_rate: float = 1.5  # m/s (WPNAV_SPEED_DN 150, LAND_SPEED_HIGH)
    land_speed: float = 0.5  # m/s below land_slow_alt (LAND_SPEED 50)
    land_slow_alt: float = 10.0  # m
    takeoff_alt: float = 30.0  # m, NAV_TAKEOFF altitude when param7 is 0
    rtl_alt: float = 30.0  # m, RTL climbs to this if lower (RTL_ALT)
    fall_speed: float = 15.0  # m/s once the battery is empty
    initial_mode: str = "STABILIZE"
    disarm_delay: float = 10.0  # s landed and armed before auto-disarm (DISARM_DELAY); 0 = never
    mission_capacity: int = 700  # items including home (NO_SPACE above)
    home_radius: float = 10.0  # m: "at home" for charge/service
    gps_lost_action: str = "land"  # "land" (EKF failsafe, ArduPilot default) or "hold" (ALT_HOLD)

    def __post_init__(self) -> None:
        for name in ("cruise_speed", "climb_rate", "descent_rate", "land_speed", "fall_speed"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if self.gps_lost_action not in ("land", "hold"):
            raise ValueError("gps_lost_action must be 'land' or 'hold'")
        if self.mission_capacity < 1:
            raise ValueError("mission_capacity must be >= 1")
        parse_mode(self.initial_mode)


@dataclass(frozen=True)
class PowerParams:
    """Power draw p = p_m + p_p + p_e (paper eq. 4); p_m depends on the flight phase."""

    hover_w: float = 180.0
    cruise_w: float = 200.0
    climb_w: float = 250.0
    descent_w: float = 150.0
    idle_w: float = 20.0  # armed on the ground, propellers at idle
    payload_w: float = 5.0  # p_p: the camera (0 once dead)
    electronics_w: float = 6.0  # p_e: autopilot, radio, GPS; drawn whenever powered


@dataclass(frozen=True)
class MaintenanceParams:
    """Charge and service at home; both run at once, the vehicle is unavailable until both end."""

    charge_s: float = 60.0
    service_s: float = 120.0
    charge_below_soc: float = 0.95  # charge when landed at home below this SOC
    retrieve_s: float = 0.0  # > 0: a grounded vehicle landed away from home is carried home after this


@dataclass(frozen=True)
class ScheduledFault:
    """A fault injected at sim time t (seconds); duration > 0 clears it again after that long."""

    t: float
    fault: Fault
    duration: float = 0.0


@dataclass
class VehicleSpec:
    """Everything needed to build one Vehicle (from a scenario)."""

    sysid: int
    home_en: tuple[float, float]
    initial_soc: float = 1.0
    flight: FlightParams = field(default_factory=FlightParams)
    power: PowerParams = field(default_factory=PowerParams)
    battery: BatteryParams = field(default_factory=BatteryParams)
    maintenance: MaintenanceParams = field(default_factory=MaintenanceParams)
    faults: list[ScheduledFault] = field(default_factory=list)
    random_faults: RandomFaultRates | None = None
