"""``swarm batch --scheduler``: a campaign on a real Dask scheduler and two workers, started as
processes with Dask's own commands on 127.0.0.1, interrupted and resumed, gives the same rows
as the same campaign run on this machine's processes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swarm.cli import main
from tests.integration.procs import process

pytest.importorskip("distributed")

# alone: a swarm or a CPU load of its own, run one at a time (make test)
pytestmark = [pytest.mark.integration, pytest.mark.alone]

COUNT, CHUNK = 12, 2


def _wait_for(pred, timeout_s: float, what: str, proc: subprocess.Popen | None = None) -> None:
    """Until pred() holds (looked at as the files change, every 20 ms), or fail saying what."""
    deadline = time.monotonic() + timeout_s
    tick = threading.Event()  # never set: a timed wait between looks
    while not pred():
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"{what}: the process ended first (rc {proc.returncode})")
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {timeout_s:g} s")
        tick.wait(0.02)


def _rows(path: Path) -> dict[str, dict]:
    """Rows by scenario, without the wall time (the only field that depends on the machine)."""
    out = {}
    for line in path.read_text().splitlines():
        r = json.loads(line)
        r.pop("wall_s")
        out[r["file"]] = r
    return out


def _lines(path: Path) -> int:
    return len(path.read_text().splitlines()) if path.exists() else 0


def _interrupt_and_resume(args: list[str], out: Path, log: Path) -> int:
    """Run ``swarm batch`` ARGS, Ctrl-C it once the first chunk is in, run it again to the end;
    how many rows the first run had kept."""
    with process(args, output=log) as b:
        _wait_for(lambda: _lines(out / "results.jsonl") >= CHUNK, 120, "the first chunk's rows",
                  b)
        os.kill(b.pid, signal.SIGINT)  # the operator's Ctrl-C
        assert b.wait(timeout=30) == 130
    first = _lines(out / "results.jsonl")
    assert CHUNK <= first < COUNT, "interrupted after the first chunk, before the end"
    text = log.read_text()
    assert "interrupted" in text and "run the same command again" in text
    again = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"resuming: {first} already done" in again.stderr  # only what is missing runs
    assert _lines(out / "results.jsonl") == COUNT
    return first


def test_a_campaign_interrupted_and_resumed_on_a_dask_cluster_or_here_equals_one_run(tmp_path):
    camp = tmp_path / "campaign"
    assert main(["montecarlo", "--lazy", "--count", str(COUNT), "--seed", "31", "--duration",
                 "8", "--out", str(camp)]) == 0
    assert not list(camp.glob("mc-*.toml"))  # lazy: no scenario files
    ref = tmp_path / "ref"
    assert main(["batch", str(camp), "--out", str(ref), "--chunk", str(CHUNK)]) == 0
    assert _lines(ref / "results.jsonl") == COUNT
    batch = [sys.executable, "-m", "swarm", "batch", str(camp), "--chunk", str(CHUNK)]

    here = tmp_path / "here"
    _interrupt_and_resume(batch + ["--out", str(here)], here, tmp_path / "here.log")
    assert _rows(here / "results.jsonl") == _rows(ref / "results.jsonl")

    sched_file = tmp_path / "scheduler.json"
    dask = [sys.executable, "-m", "dask"]
    with process(dask + ["scheduler", "--host", "127.0.0.1", "--port", "0", "--scheduler-file",
                         str(sched_file), "--no-dashboard"],
                 output=tmp_path / "scheduler.log") as s:
        _wait_for(lambda: sched_file.exists() and "address" in sched_file.read_text(), 30,
                  "the scheduler's address file", s)
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        workers = [process(dask + ["worker", "--scheduler-file", str(sched_file), "--host",
                                   "127.0.0.1", "--nthreads", "1", "--no-dashboard",
                                   "--local-directory", str(tmp_path / f"dask{k}")],
                           output=tmp_path / f"worker{k}.log") for k in range(2)]
        with workers[0] as w0, workers[1] as w1:
            cluster = tmp_path / "cluster"
            _interrupt_and_resume(batch + ["--out", str(cluster), "--scheduler", address],
                                  cluster, tmp_path / "cluster.log")
            for w in (w0, w1):
                assert w.poll() is None
    assert _rows(cluster / "results.jsonl") == _rows(ref / "results.jsonl")
    assert (cluster / "report.txt").read_text().splitlines()[:6] == \
        (ref / "report.txt").read_text().splitlines()[:6]


def test_a_bad_scenario_is_a_failed_row_and_the_campaign_goes_on(tmp_path):
    from swarm.sim import montecarlo

    camp = tmp_path / "files"
    montecarlo.generate(2, 5, camp, duration=5.0)
    (camp / "broken.toml").write_text("name = [unclosed\n", encoding="utf-8")
    (camp / "empty.toml").write_text("name = 'x'\n", encoding="utf-8")
    out = tmp_path / "out"
    assert main(["batch", str(camp), "--out", str(out)]) == 1  # no-go: two failed
    rows = _rows(out / "results.jsonl")
    assert set(rows) == {"broken.toml", "empty.toml", "mc-5-0000000.toml", "mc-5-0000001.toml"}
    assert "TOML" in rows["broken.toml"]["error"] and "error" in rows["empty.toml"]
    assert all(rows[f]["hard_constraints_ok"] for f in rows if f.startswith("mc-"))
    assert "errors                         2" in (out / "report.txt").read_text()

