"""`sim stub`: a PX4- or ArduPilot-compatible MAVLink stub autopilot, one process per vehicle.

Layers: ``server`` (links, protocols, mission-clock loop) -> ``personality``/``px4``/
``ardupilot`` (what is autopilot-specific) -> ``vehicle`` (modes, failsafes, navigator,
fixed-step physics) -> ``airframes`` (unicycle / fixed-wing, multicopter). ``telemetry`` builds
the periodic messages, ``setpoint`` checks offboard setpoints, ``params`` holds the parameter
table, ``groundtruth`` writes truth.csv and summary.json. Start with ``python -m sim.stub`` or
``sim stub``.
"""
