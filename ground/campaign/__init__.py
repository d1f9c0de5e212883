"""Vehicles flown in this process: the batch engine, the in-process path, sweeps and their statistics and
figures."""
