"""The fleet's MQTT bus: topic layout (``topics``), validated payloads (``messages``), what a
companion accepts (``inbox``, pure logic) and the broker connection (``client``)."""
