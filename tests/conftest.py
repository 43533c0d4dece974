"""Shared fixtures: the paper's scenario and its model."""

from __future__ import annotations

from pathlib import Path

import pytest

from swarm.config import load_scenario
from swarm.scenario import build

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.toml"


@pytest.fixture(scope="session")
def paper_model():
    return build(load_scenario(PAPER))


@pytest.fixture(scope="session")
def paper_exact(paper_model):
    from swarm.sim.exact import simulate_exact

    return simulate_exact(paper_model)
