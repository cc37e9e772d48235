"""Link impairment: the UDP proxy between a stub and the companion (``proxy``) and ``sim
impair`` (``cli``). Its own room beside ``faults``: the fleet launcher puts proxies into runs
and the fault matrix uses the fleet, so impairment sits below both."""
