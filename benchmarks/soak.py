"""Soak: one long SITL run (default 30 min, about a drone battery) with every process it starts
sampled once a minute from /proc (Linux): resident memory, CPU over the minute, open files, and
the run folder's file sizes. Prints the first and last minute of each, the growth per hour of
each file, and the run's verdict with each agent's lateness and message loss.

    python benchmarks/soak.py [CONFIG] [--minutes 30] [--every 60] --out DIR [--sitl-arg=ARG ...]

CONFIG defaults to configs/soak.toml (the paper-field formation about a target that circles
inside the fence, so that the run can last). The samples are in DIR/soak.csv, the run in
DIR/run. Ctrl-C stops the run (swarm sitl ends its processes) and still prints the table.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from swarm.cli import sitl_verdict

ROOT = Path(__file__).resolve().parents[1]
TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")


def children(root: int) -> dict[int, list[str]]:
    """Every live descendant of ``root`` (pid -> argv), from /proc."""
    parent: dict[int, int] = {}
    argv: dict[int, list[str]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            parent[int(d.name)] = int(stat.rsplit(")", 1)[1].split()[1])
            argv[int(d.name)] = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except (OSError, ValueError, IndexError):
            continue
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        for c, pp in parent.items():
            if pp == p and c not in out:
                out[c] = argv[c]
                todo.append(c)
    return out


def label(argv: list[str]) -> str:
    """A short name for one of the run's processes: 'agent 3', 'mock 3', 'target', ..."""
    def after(flag: str) -> str | None:
        return argv[argv.index(flag) + 1] if flag in argv[:-1] else None

    if "mock_vehicle" in argv:
        return "target mock" if after("--role") == "target" else f"mock {after('--agent')}"
    if "swarm" in argv:
        sub = argv[argv.index("swarm") + 1] if argv.index("swarm") + 1 < len(argv) else "?"
        agent = after("--agent")
        return f"{sub} {agent}" if agent else sub
    return " ".join(a for a in argv[:3] if a)


def sample(pid: int) -> tuple[float, float, int] | None:
    """(resident MB, CPU seconds so far, open files) of one process, None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        rss_pages = int(Path(f"/proc/{pid}/statm").read_text().split()[1])
        fds = len(os.listdir(f"/proc/{pid}/fd"))
    except (OSError, ValueError, IndexError):
        return None
    cpu = (int(stat[11]) + int(stat[12])) / TICK  # utime + stime
    return rss_pages * PAGE / 1e6, cpu, fds


def sizes(folder: Path) -> dict[str, int]:
    """Bytes of every file under the run folder, by relative path."""
    return {str(f.relative_to(folder)): f.stat().st_size
            for f in sorted(folder.rglob("*")) if f.is_file()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", nargs="?", default=str(ROOT / "configs" / "soak.toml"))
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--every", type=float, default=60.0, help="seconds between samples")
    ap.add_argument("--out", required=True)
    ap.add_argument("--sitl-arg", action="append", default=[], metavar="ARG",
                    help="passed on to swarm sitl (repeatable), e.g. --sitl-arg=--autopilot=mixed")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    run = out / "run"
    with open(out / "sitl.log", "w") as log:
        sitl = subprocess.Popen([sys.executable, "-m", "swarm", "sitl", a.config, "--duration",
                                 str(a.minutes * 60.0), "--out", str(run), *a.sitl_arg],
                                cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT)
        rows, interrupted = _watch(sitl, run, a.every)
    with open(out / "soak.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["t_s", "process", "rss_mb", "cpu_pct", "open_files", "bytes"])
        w.writeheader()
        w.writerows(rows)
    report(rows, run, interrupted)
    return 0 if sitl.returncode == 0 else 1


def _watch(sitl: subprocess.Popen, run: Path, every: float) -> tuple[list[dict], bool]:
    """Sample the run's processes and files every ``every`` s until it ends (or Ctrl-C)."""
    rows: list[dict] = []
    last: dict[str, tuple[float, float]] = {}  # label -> (time, cpu seconds)
    t0 = time.monotonic()
    interrupted = False
    try:
        while sitl.poll() is None:
            now = time.monotonic()
            procs = {sitl.pid: ["swarm", "sitl (recorder)"], **children(sitl.pid)}
            for pid, argv in sorted(procs.items()):
                s = sample(pid)
                if s is None:
                    continue
                name = label(argv)
                t_prev, c_prev = last.get(name, (now, s[1]))
                cpu_pct = 100.0 * (s[1] - c_prev) / (now - t_prev) if now > t_prev else None
                last[name] = (now, s[1])
                rows.append({"t_s": round(now - t0, 1), "process": name, "rss_mb": round(s[0], 1),
                             "cpu_pct": None if cpu_pct is None else round(cpu_pct, 1),
                             "open_files": s[2]})
            if run.exists():
                for f, b in sizes(run).items():
                    rows.append({"t_s": round(now - t0, 1), "process": f"file {f}",
                                 "bytes": b})
            # wait for the next sample or the end of the run, whichever comes first
            try:
                sitl.wait(timeout=every)
            except subprocess.TimeoutExpired:
                pass
    except KeyboardInterrupt:
        interrupted = True
        sitl.send_signal(signal.SIGINT)
        sitl.wait(timeout=120)
    return rows, interrupted


def report(rows: list[dict], run: Path, interrupted: bool) -> None:
    """The first and last sample of every process and file, and the run's verdict."""
    by: dict[str, list[dict]] = {}
    for r in rows:
        by.setdefault(r["process"], []).append(r)
    print(f"{'process':<16} {'RSS MB first/last':>18} {'CPU % 2nd/last':>15} "
          f"{'files first/last':>17}")
    for name, rs in sorted(by.items()):
        if name.startswith("file "):
            continue
        cpu = [r["cpu_pct"] for r in rs if r["cpu_pct"] is not None]
        c0, c1 = (cpu[0], cpu[-1]) if cpu else (float("nan"), float("nan"))
        print(f"{name:<16} {rs[0]['rss_mb']:>8.1f} {rs[-1]['rss_mb']:>9.1f} {c0:>7.1f} {c1:>7.1f} "
              f"{rs[0]['open_files']:>8} {rs[-1]['open_files']:>8}")
    print(f"\n{'file':<40} {'MB last':>9} {'MB per hour':>12}")
    for name, rs in sorted(by.items()):
        if not name.startswith("file ") or len(rs) < 2:
            continue
        dt_h = (rs[-1]["t_s"] - rs[0]["t_s"]) / 3600.0
        rate = (rs[-1]["bytes"] - rs[0]["bytes"]) / 1e6 / dt_h if dt_h > 0 else float("nan")
        print(f"{name[5:]:<40} {rs[-1]['bytes'] / 1e6:>9.2f} {rate:>12.2f}")
    s_path = run / "summary.json"
    if not s_path.exists():
        print("\nno summary.json: the run did not finish"
              + (" (interrupted)" if interrupted else ""))
        return
    s = json.loads(s_path.read_text())
    print(f"\n{sitl_verdict(s)}; hard limits ok {s.get('hard_constraints_ok')}, final error "
          f"{s.get('final_max_abs_distance_error_m')} m, collision free {s.get('collision_free')}")
    for i, ag in sorted(s.get("agents", {}).items()):
        print(f"  agent {i}: missed periods {ag.get('missed_periods')}, loop jitter "
              f"{ag.get('loop_jitter_s')} s, message loss {ag.get('message_loss')}")


if __name__ == "__main__":
    sys.exit(main())
