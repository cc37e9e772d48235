"""`sim stub`: a PX4-compatible MAVLink stub autopilot, one process per vehicle.

Layers: ``server`` (links, protocols, mission-clock loop) -> ``personality``/``px4`` (what is
autopilot-specific) -> ``vehicle`` (modes, failsafes, navigator, fixed-step physics) ->
``airframes`` (unicycle, multicopter). ``telemetry`` builds the periodic messages,
``setpoint`` checks offboard setpoints, ``params`` holds the parameter table, ``groundtruth``
writes truth.csv and summary.json. Start with ``python -m sim.stub`` or ``sim stub``.
"""
