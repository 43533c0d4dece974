"""A unicycle vehicle over real MAVLink, PX4- or ArduPilot-flavoured (software in the loop)."""
