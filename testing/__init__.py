"""Test harnesses (not part of the installed product): processes for tests, a hostile ground station, the soak."""
