"""swarm chaos: a 25 s campaign of faults on paper-field (tests/configs/chaos_short.toml), every
invariant checked on ground truth and on what the agents published."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from tests.conftest import ROOT

pytestmark = pytest.mark.integration


def test_a_short_fault_campaign_keeps_every_invariant(tmp_path):
    out = tmp_path / "chaos"
    r = subprocess.run([sys.executable, "-m", "swarm", "chaos",
                        str(ROOT / "configs" / "paper-field.toml"), "--plan",
                        str(ROOT / "tests" / "configs" / "chaos_short.toml"), "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    report = json.loads((out / "chaos.json").read_text())
    rows = report["invariants"]
    failed = [x for x in rows if not x["ok"]]
    assert r.returncode == 0 and not failed, (failed, r.stdout[-3000:])
    kinds = {x["fault"].split()[0] for x in rows if "fault" in x}
    assert kinds == {"mesh_burst", "gnss_glitch", "clock_jump", "flood", "target_loss"}
    # every fault was carried out at its time, and the terminal says so line by line
    done = {(e["fault"], e["action"]) for e in report["faults"]}
    assert ("target_loss at 17 s", "end") in done and ("flood at 10 s", "start") in done
    assert r.stdout.count("ok   ") == len(rows) and "verdict: every invariant held" in r.stdout
    assert (out / "logs" / "flood.log").exists()
