"""Fleet orchestration: plans of stub processes on their ports, ``FleetRun`` (the processes of
one run), the launch (``sim fleet``), distributed runs with their broker, whole runs in process
(``runs``), the lockstep time authority and the ground operator."""
