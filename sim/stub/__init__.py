"""`sim stub`: a PX4- or ArduPilot-compatible MAVLink stub autopilot, one process per vehicle.

Layers: ``process`` -> ``server`` (links, dispatch, commands, mission-clock loop; ``services``
the small protocols) -> ``personality``/``px4``/``ardupilot`` (what is autopilot-specific) ->
``vehicle`` (arming, modes, fixed-step physics; mixins ``failsafes``, ``guided``,
``navigator``; vocabulary ``modes``) -> ``airframes`` (unicycle / fixed-wing, multicopter).
``build`` makes a stub's parts from its config, ``telemetry`` builds the periodic messages,
``setpoint`` checks offboard setpoints, ``params`` holds the parameter table, ``groundtruth``
writes truth.csv and summary.json. Start with ``python -m sim.stub`` or ``sim stub``.
"""
