"""Target-enclosing swarm stack: formation, law, deployed controller, simulator, agent."""

__version__ = "0.1.0"
