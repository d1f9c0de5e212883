"""The autopilot step's fast path: the vehicles in a steady flight stepped together (`steady`: who is steady, the
checks, what is held for the vehicles' objects) and the steady step in one compiled call (`step`)."""
