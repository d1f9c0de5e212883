"""How missions are flown: the reference of mission items, its time laws, feasibility, obstacle guidance and
detours, repositioning."""
