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
    ekf_failsafe_s: float = 7.0  # GPS lost airborne: EKF failsafe after this long (measured 6-9 s in SITL)

    def __post_init__(self) -> None:
        for name in ("cruise_speed", "climb_rate", "descent_rate", "land_speed", "fall_speed"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if not self.ekf_failsafe_s >= 0:
            raise ValueError("ekf_failsafe_s must be >= 0")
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

    charge_s: float = 60.0  # "home": time on the charger; "swap": time powered off while the pack is changed
    service_s: float = 120.0
    charge_below_soc: float = 0.95  # charge when landed at home below this SOC
    retrieve_s: float = 0.0  # > 0: a grounded vehicle landed away from home is carried home after this
    #: "none": the pack never recharges (real ArduPilot); "home": charged in place at home (the paper's demo);
    #: "swap": landed at home, powered off for charge_s, then a reboot with a full pack (time_boot_ms restarts)
    charge: str = "none"

    def __post_init__(self) -> None:
        if self.charge not in CHARGE_MODES:
            raise ValueError(f"charge must be one of {list(CHARGE_MODES)}, not {self.charge!r}")
        if self.charge_s < 0 or self.service_s < 0 or self.retrieve_s < 0:
            raise ValueError("charge_s, service_s and retrieve_s must be >= 0")


CHARGE_MODES = ("none", "home", "swap")
AUTOPILOTS = ("ardupilot", "px4")
STREAM_MODES = ("request", "always")
#: Camera component ids the mock can be (MAV_COMP_ID_CAMERA .. CAMERA6); 0 = no camera.
CAMERA_COMPIDS = (0, 100, 101, 102, 103, 104, 105)
#: Measured on the real ArduCopter SITL (docs/mock.md): arming refused until about 41-47 simulated s after
#: boot; the mock's default is that delay scaled by 1/5 (SITL's usual --speedup), so demos stay fast.
REAL_READY_S = 45.0
DEFAULT_READY_S = REAL_READY_S / 5.0


def parse_camera(value: int | str) -> int:
    """A camera option ("none", "0" or a compid such as 100 / "100") as a compid, 0 = none; ValueError else."""
    if isinstance(value, str):
        text = value.strip().lower()
        if text == "none":
            return 0
        if not text.isdigit():
            raise ValueError(f"camera must be 'none' or a compid {list(CAMERA_COMPIDS[1:])}, not {value!r}")
        value = int(text)
    if isinstance(value, bool) or value not in CAMERA_COMPIDS:
        raise ValueError(f"camera must be 'none' or a compid {list(CAMERA_COMPIDS[1:])}, not {value!r}")
    return int(value)


@dataclass(frozen=True)
class AutopilotParams:
    """The firmware personality: dialect, telemetry streams, boot readiness, payload and refusals."""

    autopilot: str = "ardupilot"  # "ardupilot" (ArduCopter) or "px4" (PX4 main/sub custom modes)
    streams: str = ""  # "request" (only HEARTBEAT until asked, ArduPilot), "always" (old mock); "" = per autopilot
    ready_s: float = DEFAULT_READY_S  # simulated s after boot before arming is allowed (EKF and GPS ready)
    camera: int = 100  # camera component id; 0 = no camera component
    deny_missions: bool = False  # answer every MISSION_COUNT with MAV_MISSION_DENIED (a refusing vehicle)
    batt_fs_low_act: int = 2  # BATT_FS_LOW_ACT: 0 none, 1 LAND, 2 RTL (ArduCopter numbering)
    batt_fs_crt_act: int = 1  # BATT_FS_CRT_ACT: 0 none, 1 LAND, 2 RTL

    def __post_init__(self) -> None:
        if self.autopilot not in AUTOPILOTS:
            raise ValueError(f"autopilot must be one of {list(AUTOPILOTS)}, not {self.autopilot!r}")
        if self.streams not in ("", *STREAM_MODES):
            raise ValueError(f"streams must be one of {list(STREAM_MODES)}, not {self.streams!r}")
        if not self.ready_s >= 0:
            raise ValueError("ready_s must be >= 0")
        if self.camera not in CAMERA_COMPIDS:
            raise ValueError(f"camera must be 'none' or a camera compid {list(CAMERA_COMPIDS[1:])}")
        for name in ("batt_fs_low_act", "batt_fs_crt_act"):
            if getattr(self, name) not in (0, 1, 2):
                raise ValueError(f"{name} must be 0 (none), 1 (LAND) or 2 (RTL)")

    @property
    def stream_mode(self) -> str:
        """The streams behaviour in effect: ArduPilot waits to be asked, PX4 streams from boot."""
        if self.streams:
            return self.streams
        return "always" if self.autopilot == "px4" else "request"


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
    autopilot: AutopilotParams = field(default_factory=AutopilotParams)
