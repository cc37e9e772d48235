"""The fault matrix (``sim faults``): lockstep runs with one fault each and what they must show."""
