"""A mock ArduPilot SITL fleet speaking MAVLink 2; independent of gcs_assign and policies.

from sitl_mock import Fleet, Vehicle
with Fleet(n=2, outs=["udpout:127.0.0.1:14550"], scenario="builtin:case1", speed=10.0) as fleet:
    fleet.vehicles[0].soc, fleet.vehicles[0].position, fleet.vehicles[0].mode
"""

__version__ = "0.1.0"

from sitl_mock import mav as _mav  # noqa: F401  (sets MAVLINK20=1 before pymavlink loads)
from sitl_mock.faults import Fault, FaultKind
from sitl_mock.fleet import Fleet
from sitl_mock.scenario import Scenario, ScenarioError, load_scenario
from sitl_mock.vehicle import Vehicle

__all__ = ["Fault", "FaultKind", "Fleet", "Scenario", "ScenarioError", "Vehicle", "__version__", "load_scenario"]
