"""``python -m sim.stub``: run one stub autopilot."""

import sys

from sim.stub.cli import main

sys.exit(main())
