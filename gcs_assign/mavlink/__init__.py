"""The MAVLink layer: transports and the per-sysid link (`link`), MAVLink 2 signing (`signing`), the mission
transfer state machines (`mission_transfer`) and COMMAND_LONG sequences with ack tracking (`commands`).

Nothing here knows the MDP: it moves frames and runs protocol state machines. Autopilot dialects (which
mode number means what, how a mission is started) live in `gcs_assign.autopilot`.
"""
