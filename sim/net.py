"""Loopback: where every process of a simulated run binds and sends (one definition)."""

LOOPBACK = "127.0.0.1"
