"""``python -m sim.serial_bridge``: the documented command line of the pty <-> UDP bridge.

A runner only: it calls ``main()`` of sim.tools.serial_bridge, where the code lives."""

import sys

from sim.tools.serial_bridge import main

if __name__ == "__main__":
    sys.exit(main())
