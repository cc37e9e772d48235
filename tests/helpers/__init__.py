"""Reusable test helpers: free loopback ports, processes ended by pid, a stub launcher, and a
small asyncio MAVLink peer built on the project's codec and UDP link."""
