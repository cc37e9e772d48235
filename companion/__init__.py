"""Companion-computer guidance for UAV fleets.

``companion.guidance`` is the pure numpy core (no I/O, no clock). The rest of the package wraps
it: configuration schemas, frames, MAVLink links, vehicle sessions, setpoint adapters, target and
wind estimation, the fleet service (``companion.fleet``), the bus and the lockstep participant.
"""
