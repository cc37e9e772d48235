"""Stand-ins for the world and the fleet: ``world`` (kinematics, scenarios, the simulator),
``stub`` (the MAVLink stub autopilot), ``fleet`` (the launcher and whole runs), ``impair`` (the
link impairment proxy), ``faults`` (the fault matrix) and ``tools`` (target publisher, serial
bridge, operator CLI); ``cli`` is the ``sim`` command. May import anything of ``companion``."""
