"""``python -m sim.broker``: the documented command line of the fleet's Mosquitto broker.

A runner only: it calls ``main()`` of sim.fleet.broker, where the code lives."""

import sys

from sim.fleet.broker import main

if __name__ == "__main__":
    sys.exit(main())
