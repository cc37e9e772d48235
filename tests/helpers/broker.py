"""pytest fixtures for a real Mosquitto broker (a thin layer over ``sim.fleet.broker``).

Import the fixtures into a test module by name::

    from tests.helpers.broker import broker_factory, mosquitto
    __all__ = ["broker_factory", "mosquitto"]  # fixtures used by name

``mosquitto`` is a broker for fleet ``test`` with users uav1..uav3, operator, target and
monitor on a free 127.0.0.1 port; ``broker_factory(**kw)`` makes more
(``sim.fleet.broker.Mosquitto`` keywords: ``sysids``, ``topics``, ``tls``, ...). Every broker is
ended by its pid after the test.
``bus_client(broker, username, **kw)`` builds a ``BusClient`` with that user's password (and,
for ``operator``, the broker's operator key to sign commands and obstacle sets).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from companion.bus.client import BusClient
from companion.bus.topics import Topics
from sim.fleet.broker import Mosquitto

TEST_FLEET = "test"
BrokerFactory = Callable[..., Mosquitto]


def bus_client(broker: Mosquitto, username: str, **kwargs: Any) -> BusClient:
    """A client of ``broker`` as ``username`` (not started)."""
    kwargs.setdefault("tls", broker.tls is not None)
    kwargs.setdefault("tls_ca_file", None if broker.tls is None else broker.tls.ca_file)
    if username == "operator":
        kwargs.setdefault("operator_key", broker.operator_key)
    return BusClient(broker.topics, host=broker.host, port=broker.port, username=username,
                     password=broker.password(username), **kwargs)


@pytest.fixture
def broker_factory(tmp_path: Path) -> Iterator[BrokerFactory]:
    """Start brokers (``Mosquitto`` keywords); each is stopped by pid after the test."""
    started: list[Mosquitto] = []

    def make(**kwargs: Any) -> Mosquitto:
        kwargs.setdefault("topics", Topics(fleet=TEST_FLEET))
        broker = Mosquitto(tmp_path / f"broker{len(started)}", **kwargs)
        started.append(broker)
        broker.start()
        return broker

    yield make
    for broker in started:
        broker.stop()


@pytest.fixture
def mosquitto(broker_factory: BrokerFactory) -> Mosquitto:
    """A broker for fleet ``test`` with users uav1..uav3, operator, target, monitor."""
    return broker_factory(sysids=range(1, 4))
