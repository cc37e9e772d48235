"""Per-vehicle parts of the companion: the vehicle sessions (pymavlink and MAVSDK), offboard
lifecycle, commands."""
