"""Exception hierarchy: one root, specific subclasses built with the offending value."""

from __future__ import annotations


class SwarmError(Exception):
    """Root of every error this package raises on purpose."""


class ConfigError(SwarmError, ValueError):
    """A scenario or fleet file is malformed; ``key`` names the offending key path."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"{key}: {problem}" if key else problem)


class InfeasibleFormation(SwarmError, ValueError):
    """The desired formation cannot be realised within the hard distance limits."""


class LinkError(SwarmError, RuntimeError):
    """The vehicle link failed (no heartbeat, command refused or timed out)."""


class NoPositionYet(LinkError):
    """The autopilot answers but has no position estimate yet (no first GNSS fix)."""


class MessageError(SwarmError, ValueError):
    """A mesh message could not be decoded or is implausible."""


class RecordingError(SwarmError, ValueError):
    """An agent input recording is missing, truncated at its start, or of another version."""


class MeshError(SwarmError, RuntimeError):
    """The Zenoh session could not be opened (an endpoint that cannot be bound or reached)."""
