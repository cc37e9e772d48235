"""The fleet service: one companion process guiding its vehicles (the run, its preflight, state,
replay and daemon entry)."""
