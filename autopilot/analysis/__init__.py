"""The laws' linear analysis: the closed loop linearized about hover, delay margins and noise gains (no I/O)."""
