"""Telemetry-to-state estimation: SOC filter, range and feasibility flags, fault index, per-vehicle fusion.

Modules: `soc` (SocFilter), `range` (eq. 4-8), `faults` (FaultMap, Table 1), `vehicle` (VehicleEstimate).
"""
