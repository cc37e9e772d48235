"""The world model: the unicycle kinematics, the scenario (vehicles, target, obstacles, wind),
the kinematic simulator, and ``sim scenario``."""
