"""The research side of the ground station: the reproduction report, the robustness study and their flight plan."""
