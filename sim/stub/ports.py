"""The port plan of stub instance i (one vehicle or a ``sim stub --count N`` host).

PX4 SITL numbers its instances' UDP ports from fixed bases (architecture: Processes and ports):
the API link binds 14580+i and sends to 14540+i, the GCS link binds 18570+i and sends to
14550. That scheme clashes with itself: the API remote 14540+i is the GCS port 14550 at i = 10
and the API bind port of instance i - 40 from i = 40 on. :func:`port_plan` keeps PX4's numbers
wherever they are free of such a clash and moves the others to a block of its own.
"""

from __future__ import annotations

from dataclasses import dataclass

from sim.stub.config import API_BIND_BASE, API_REMOTE_BASE, GCS_BIND_BASE, GCS_REMOTE_PORT

PX4_PLAN_INSTANCES = 40
"""Instances 0..39 keep PX4 SITL's numbers (14540+i would reach 14580, the API bind base)."""
PX4_GCS_CLASH_INSTANCE = GCS_REMOTE_PORT - API_REMOTE_BASE
"""Instance 10: its PX4 API remote would be 14550, the GCS port."""
EXTENDED_BASE = 15000
"""The block of the other instances: 3 ports each (API remote, API bind, GCS bind) from here,
between PX4's API ports (14540..14619) and its GCS bind ports (18570..18609)."""
EXTENDED_CAPACITY = (GCS_BIND_BASE - EXTENDED_BASE) // 3
"""Instances the block holds (1190): the plan raises ValueError beyond."""


@dataclass(frozen=True)
class PortPair:
    """The UDP ports of one instance (all on the loopback unless told otherwise)."""

    api_bind: int
    api_remote: int
    gcs_bind: int
    gcs_remote: int


def port_plan(instance: int) -> PortPair:
    """The ports of stub instance ``instance`` (>= 0).

    Instances 0..39 except 10 have PX4 SITL's: API bind 14580+i, API remote 14540+i, GCS bind
    18570+i, GCS remote 14550 (the one port every GCS link sends to). Instance 10 and the
    instances from 40 on take the k-th slot of the extended block (k = 0 for instance 10,
    k = i - 39 from 40 on): API remote 15000+3k, API bind 15001+3k, GCS bind 15002+3k. No two
    instances (up to EXTENDED_CAPACITY beyond PX4's) share a port, and none of their ports is
    the GCS port 14550 (tests/test_stub_host.py checks 1000 instances).
    """
    if instance < 0:
        raise ValueError(f"instance must be >= 0, got {instance}")
    if instance < PX4_PLAN_INSTANCES and instance != PX4_GCS_CLASH_INSTANCE:
        return PortPair(API_BIND_BASE + instance, API_REMOTE_BASE + instance,
                        GCS_BIND_BASE + instance, GCS_REMOTE_PORT)
    k = 0 if instance == PX4_GCS_CLASH_INSTANCE else instance - PX4_PLAN_INSTANCES + 1
    if k >= EXTENDED_CAPACITY:
        raise ValueError(f"instance {instance}: the port plan holds "
                         f"{PX4_PLAN_INSTANCES - 1 + EXTENDED_CAPACITY} instances")
    base = EXTENDED_BASE + 3 * k
    return PortPair(base + 1, base, base + 2, GCS_REMOTE_PORT)
