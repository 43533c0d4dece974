"""Simulators: the exact law (``exact``), the deployed onboard core (``deployed``), Monte Carlo."""
