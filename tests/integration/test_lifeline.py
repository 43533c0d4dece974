"""A child bound with swarm.field.lifeline ends when its runner is killed outright."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import ROOT

# the runner starts the child as swarm sitl does (its own session, the lifeline in its
# environment) and prints its pid; the child binds itself and sleeps
RUNNER = """
import subprocess, sys, os
from swarm.field import lifeline
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], start_new_session=True,
                         env={**os.environ, **lifeline.env_for_child()}, stdout=subprocess.PIPE)
child.stdout.readline()  # bound
print(child.pid, flush=True)
child.wait()
"""
CHILD = """
import time
from swarm.field import lifeline
lifeline.bind_to_parent()
print("bound", flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the parent-death signal")
@pytest.mark.parametrize("bound", [True, False])
def test_a_killed_runner_takes_its_children_with_it(bound):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child_code = CHILD if bound else CHILD.replace("lifeline.bind_to_parent()", "")
    runner = subprocess.Popen([sys.executable, "-c", RUNNER, child_code], env=env,
                              stdout=subprocess.PIPE, text=True)
    child = int(runner.stdout.readline())
    try:
        runner.kill()
        runner.wait(timeout=10)
        deadline = time.monotonic() + (5.0 if bound else 1.0)
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.02)  # polling for the child's end, not waiting for a state
        # without the lifeline the orphan lives on (the control: the test can fail)
        assert _alive(child) is not bound
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)
        runner.stdout.close()
