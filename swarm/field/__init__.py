"""The processes and their files: agent, target source, sitl, monitor, preflight, fleet, keys."""
