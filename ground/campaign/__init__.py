"""Campaigns: many runs of one scenario (seeds, controllers): the batch engine and the in-process path, sweeps
over workers and their statistics and figures, and run after run over one pair of processes (`pair`)."""
