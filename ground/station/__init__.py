"""The terminal ground station's MAVLink client and commands (`l1quad-ground`)."""
