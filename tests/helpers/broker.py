"""A real Mosquitto broker in tests (a thin layer over ``sim.fleet.broker``).

The fixtures are in tests/conftest.py: ``mosquitto`` is a broker for fleet ``test`` with users
uav1..uav3, operator, target and monitor on a free 127.0.0.1 port; ``broker_factory(**kw)``
makes more (``sim.fleet.broker.Mosquitto`` keywords: ``sysids``, ``topics``, ``tls``, ...). Every
broker is ended by its pid after the test.
``TOPICS`` are fleet ``test``'s topics. ``bus_client(broker, username, **kw)`` builds a
``BusClient`` with that user's password (and, for ``operator``, the broker's operator key to
sign commands and obstacle sets).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from companion.bus.client import BusClient
from companion.bus.topics import Topics
from sim.fleet.broker import Mosquitto

TEST_FLEET = "test"
TOPICS = Topics(fleet=TEST_FLEET)
"""The topics of fleet ``test``."""
BrokerFactory = Callable[..., Mosquitto]
"""The ``broker_factory`` fixture: ``Mosquitto`` keywords in, a started broker out."""


def bus_client(broker: Mosquitto, username: str, **kwargs: Any) -> BusClient:
    """A client of ``broker`` as ``username`` (not started)."""
    kwargs.setdefault("tls", broker.tls is not None)
    kwargs.setdefault("tls_ca_file", None if broker.tls is None else broker.tls.ca_file)
    if username == "operator":
        kwargs.setdefault("operator_key", broker.operator_key)
    return BusClient(broker.topics, host=broker.host, port=broker.port, username=username,
                     password=broker.password(username), **kwargs)
