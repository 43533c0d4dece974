"""swarm chaos: a 25 s campaign of faults on paper-field (tests/configs/chaos_short.toml), every
invariant checked on ground truth and on what the agents published; and what the GNSS glitch
in it must show (one SITL run for both: each costs CI about 10 s of start-up and stop)."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import pytest

from tests.conftest import ROOT

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]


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
    assert kinds == {"overload", "mesh_burst", "gnss_glitch", "clock_jump", "flood",
                     "partition", "target_loss", "stall"}
    # agent 3's loop was late in the start transient (the hardest part): it said so, and its
    # vehicle kept every hard limit (the invariants) on setpoints proven for two periods
    log3 = (out / "logs" / "agent_3.log").read_text()
    assert "agent 3: overloaded: " in log3 and "agent 3: no longer overloaded" in log3
    # every fault was carried out at its time, and the terminal says so line by line
    done = {(e["fault"], e["action"]) for e in report["faults"]}
    assert ("target_loss at 17 s", "end") in done and ("flood at 10 s", "start") in done
    assert r.stdout.count("ok   ") == len(rows) and "verdict: every invariant held" in r.stdout
    assert (out / "logs" / "flood.log").exists()
    # vehicle 2's receiver jumps 5 m east for 3 s at 6 s (its autopilot accepts it): its
    # agent's gate rejects the jump and dead-reckons, holds after 2 s, and goes on when the fix
    # is back; the others never see a jump
    s = json.loads((out / "summary.json").read_text())
    g = s["agents"]["2"]["gnss"]
    assert {"rejecting", "glitch"} <= set(g["own_fix_states_s"]), g
    # about 30 reports in the 3 s (10 Hz); a late period takes only the newer of two (29 seen in CI)
    assert g["own_reports_rejected"] > 20
    log = (out / "logs" / "agent_2.log").read_text()
    # the jump against the dead-reckoned estimate: 5 m, give or take the RTK noise
    assert re.search(r"own fix ok -> rejecting: own GNSS report (4\.9\d|5\.0\d) m off", log)
    assert "own fix rejecting -> glitch" in log and "own fix glitch -> ok" in log
    for i in ("1", "3", "4", "5"):
        assert set(s["agents"][i]["gnss"]["own_fix_states_s"]) == {"ok"}
