"""The MAVLink contract: the pin (MAVLink 2, common), framing and codecs, signing, STATUSTEXT, telemetry logs and
the mission item's wire form."""
