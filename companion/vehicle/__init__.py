"""Per-vehicle parts of the companion: telemetry state, offboard lifecycle, commands."""
