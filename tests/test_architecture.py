"""Importing the core in a fresh interpreter loads no I/O or plotting library."""

import subprocess
import sys

CORE = ["swarm.frames", "swarm.formation", "swarm.law", "swarm.config", "swarm.scenario",
        "swarm.sim", "swarm.check", "swarm.results", "swarm.motion"]
FORBIDDEN = ["zenoh", "pymavlink", "mavsdk", "matplotlib"]


def test_core_imports_no_io_or_plotting():
    code = ("import sys\n"
            + "".join(f"import {m}\n" for m in CORE)
            + f"bad = [m for m in {FORBIDDEN!r} if m in sys.modules]\n"
            + "print(','.join(bad))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == ""
