"""The autopilot towards ground stations: a MAVLink vehicle on UDP (links, parameters, missions, commands, streams,
the camera component, logs)."""
