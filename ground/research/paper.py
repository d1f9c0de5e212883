"""The paper's published numbers that the report and the calibration compare against (Komiyama, Uchiyama, Masuda,
*Drones* 2025, 9, 878), and the controllers' display names."""
from __future__ import annotations

# Table 3 (scenario 1, the wind): (ISE, IAE) per controller
TABLE3 = {"stc": (149.2, 79.21), "nftstc": (101.6, 59.41), "l1-stc": (86.01, 19.01), "l1-nftstc": (61.48, 14.58)}
NAMES = {"stc": "STC", "nftstc": "NFTSTC", "l1-stc": "L1-STC", "l1-nftstc": "L1-NFTSTC"}
# the paper's ranking on both metrics, best first
ORDER = ("l1-nftstc", "l1-stc", "nftstc", "stc")
WITHOUT_L1 = ("stc", "nftstc")
METRICS = ("ise", "iae")
