"""The fleet's MQTT bus: topic layout (``topics``), validated payloads (``messages``), what a
companion accepts (``inbox``, pure logic), the broker connection (``client`` over ``mqtt``),
and the fleet service's side of it (``fleet_bus``, with the ``neighbours`` it hears)."""
