"""Analysis of runs: the trajectory table, metrics and the three figures.

Shared by the simulator, the fleet launcher (ground truth) and ``companion plot`` (a
companion's own log), so that every kind of run is measured the same way.
"""
