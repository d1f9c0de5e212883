"""Built-in references: the paper's circle, as position, velocity and acceleration (Z-up, NWU)."""
from __future__ import annotations

import math


def circle(t: float, radius_m: float = 5.0, period_s: float = 30.0, altitude_m: float = 5.0):
    """p_d, v_d, a_d of X = r sin(2 pi t / T), Y = r cos(2 pi t / T), Z = h (the paper: r 5 m, T 30 s, h 5 m)."""
    w = 2.0 * math.pi / period_s
    s, c = math.sin(w * t), math.cos(w * t)
    return ((radius_m * s, radius_m * c, altitude_m),
            (radius_m * w * c, -radius_m * w * s, 0.0),
            (-radius_m * w * w * s, -radius_m * w * w * c, 0.0))


class CircleReference:
    """The paper's circle as a reference source, parameterised by the vehicle clock from t = 0."""

    def sample(self, t_s: float, vehicle_pos=None):
        """(p_d, v_d, a_d, psi_d) at time t_s, Z-up (the vehicle position is not needed)."""
        p, v, a = circle(t_s)
        return p, v, a, 0.0
