"""The onboard core: one vehicle's whole decision as a pure step (``swarm.onboard.core``)."""
