"""deploy/install.sh into a fresh virtual environment (its system steps skipped)."""

import os
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.integration


def test_install_script_in_fresh_venv(tmp_path):
    r = subprocess.run(["bash", str(ROOT / "deploy" / "install.sh"), "--prefix",
                        str(tmp_path / "opt"), "--skip-system"], capture_output=True, text=True,
                       timeout=600, env={**os.environ, "PYTHON": sys.executable})
    assert r.returncode == 0, r.stdout + r.stderr
    assert "system steps skipped" in r.stdout
    assert (tmp_path / "opt" / "venv" / "bin" / "swarm").exists()
