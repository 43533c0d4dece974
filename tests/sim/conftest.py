"""Everything under tests/sim runs whole simulations: marked slow."""

import pytest


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "/tests/sim/" in str(item.fspath):
            item.add_marker(pytest.mark.slow)
