"""Front ends: the command line (``cli``), the desktop program (``gui``) and the benchmarks (``bench``)."""
