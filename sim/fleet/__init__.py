"""Fleet orchestration: ``adapters`` (setpoint adapter -> stub personality), ``stub_params``
(a stub's start parameters and fence), ``plans`` (port plans, the stub command line),
``ground_start`` (plans of a ground start), ``companion_config`` (the companion of a launched
fleet), ``run`` (``FleetRun``: the processes of one run), ``launch`` and ``launch_cli``
(``sim fleet``), ``distributed`` and ``broker`` (distributed runs), ``runs`` (whole runs in
process), ``lockstep`` (the time authority), ``ground`` (the ground operator process),
``processes`` and ``ports`` (children by pid, free loopback ports), ``jitter``, ``errors``."""
