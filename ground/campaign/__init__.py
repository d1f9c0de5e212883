"""Campaigns: many runs of one scenario (seeds, controllers), across the processes or in one process."""
