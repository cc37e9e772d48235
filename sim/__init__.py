"""Stand-ins for the world: kinematics, scenarios, the simulator, metrics, figures, and (later)
the MAVLink stub autopilot and the fleet launcher. May import anything of ``companion``."""
