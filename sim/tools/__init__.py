"""Tools beside a run: the target publisher (``sim target``), the serial bridge and the
operator command line (``sim operator``)."""
