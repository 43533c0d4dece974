"""``swarm batch``: a campaign of scenarios, run where the work is and kept as it finishes.

A campaign is a folder of scenario files (``swarm montecarlo --out``) or a seed range drawn on
the workers (``swarm montecarlo --lazy``: a ``campaign.toml`` and no files). Its scenarios are
cut into chunks (deployed mode: up to ``chunk`` scenarios, run as vectorised batches of one
control rate each); the chunks run in this machine's processes, or on a Dask distributed
cluster (``--scheduler ADDRESS``, the scheduler and workers started with Dask's own commands).
Each chunk's rows are appended to ``results.jsonl`` and flushed as it finishes; a run that is
interrupted (Ctrl-C, SIGTERM, a lost client) leaves every finished row there, and the same
command again runs only the chunks that are not all there (a chunk is the unit of work: its
rows are the same whichever run computes them). A scenario that cannot be loaded or run is a
row with its ``error``; the campaign goes on.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from swarm.config import load_scenario, parse_scenario
from swarm.errors import ConfigError
from swarm.sim import montecarlo

CAMPAIGN_FILE = "campaign.toml"
RESULTS = "results.jsonl"
MAX_CHUNK = 100  # deployed mode: at most this many scenarios (of one control rate) per task
MIN_TASKS = 4  # deployed mode: smaller campaigns are cut into at least this many tasks

Row = dict[str, Any]
# a chunk: ("files", (path, ...)) or ("seeds", (seed, duration, (index, ...)))
Chunk = tuple[str, tuple]


@dataclass(frozen=True)
class Source:
    """The scenarios of a campaign: files in a folder, or a seed range drawn where it runs."""

    folder: Path
    files: tuple[str, ...] = ()
    seed: int | None = None
    count: int = 0
    duration_s: float = 60.0

    @property
    def size(self) -> int:
        return len(self.files) if self.seed is None else self.count

    def name(self, k: int) -> str:
        """The ``file`` key of scenario k in results.jsonl."""
        if self.seed is None:
            return Path(self.files[k]).name
        return montecarlo.scenario_name(self.seed, k) + ".toml"

    def rates(self) -> list[float]:
        """Each scenario's control rate, Hz (a seed range's by its index; files are read)."""
        if self.seed is None:
            out = []
            for f in self.files:
                try:
                    out.append(load_scenario(f).vehicle.control_rate_hz)
                except ConfigError:
                    out.append(0.0)  # fails again on the worker, where it becomes its row
            return out
        return [float(montecarlo.rate_of(k)) for k in range(self.count)]

    def chunks(self, size: int, by_rate: bool) -> list[tuple[Chunk, list[str]]]:
        """The scenarios ``size`` at a time (with ``by_rate``: of one control rate each, so that
        a chunk is one vectorised batch), each chunk with its scenarios' names. The same cut
        in every run."""
        if by_rate:
            groups: dict[float, list[int]] = {}
            for k, r in enumerate(self.rates()):
                groups.setdefault(r, []).append(k)
            cuts = [groups[r][a:a + size] for r in sorted(groups)
                    for a in range(0, len(groups[r]), size)]
        else:
            cuts = [list(range(a, min(a + size, self.size))) for a in range(0, self.size, size)]
        out: list[tuple[Chunk, list[str]]] = []
        for idx in cuts:
            c: Chunk = (("files", tuple(self.files[k] for k in idx)) if self.seed is None
                        else ("seeds", (self.seed, self.duration_s, tuple(idx))))
            out.append((c, [self.name(k) for k in idx]))
        return out


def default_chunk(mode: str, size: int) -> int:
    """Scenarios per task: exact 1; deployed as many as keep MIN_TASKS tasks, up to MAX_CHUNK
    (a vectorised batch per control rate is cheaper per scenario the larger it is). It depends
    only on the campaign, so that a resumed run cuts it the same way."""
    if mode == "exact":
        return 1
    return max(1, min(MAX_CHUNK, -(-size // MIN_TASKS)))


def open_source(folder: Path) -> Source:
    """The campaign in ``folder``: its campaign.toml (a seed range), else its *.toml files.
    ``folder`` may also be the campaign.toml itself."""
    if folder.is_file() and folder.name == CAMPAIGN_FILE:
        folder = folder.parent
    spec = folder / CAMPAIGN_FILE
    if spec.is_file():
        try:
            doc = tomllib.loads(spec.read_text(encoding="utf-8"))["montecarlo"]
            seed, count = int(doc["seed"]), int(doc["count"])
            duration = float(doc.get("duration_s", 60.0))
        except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError) as exc:
            raise ConfigError(str(spec), f"not a campaign file ([montecarlo] seed, count, "
                                         f"duration_s): {exc}") from None
        if count < 1 or duration <= 0:
            raise ConfigError(str(spec), f"count must be >= 1 and duration_s > 0, got {count} "
                                         f"and {duration:g}")
        return Source(folder, seed=seed, count=count, duration_s=duration)
    files = tuple(sorted(str(p) for p in folder.glob("*.toml")))
    if not files:
        raise ConfigError(str(folder), f"no *.toml scenario files and no {CAMPAIGN_FILE} here")
    return Source(folder, files=files)


def write_lazy(out: Path, seed: int, count: int, duration_s: float) -> Path:
    """A seed-range campaign (``swarm montecarlo --lazy``): scenario k is drawn from (seed, k)
    where it runs, the same scenario ``swarm montecarlo`` would write as a file."""
    out.mkdir(parents=True, exist_ok=True)
    p = out / CAMPAIGN_FILE
    p.write_text(f"# swarm montecarlo --lazy: scenarios {montecarlo.scenario_name(seed, 0)} to "
                 f"{montecarlo.scenario_name(seed, count - 1)}, drawn where they run\n"
                 f"[montecarlo]\nseed = {seed}\ncount = {count}\nduration_s = {duration_s!r}\n",
                 encoding="utf-8")
    return p


# ---------------------------------------------------------------- on a worker

def _error_row(name: str, exc: BaseException | str) -> Row:
    msg = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    return {"file": name, "error": msg, "completed": False, "converged": False,
            "hard_constraints_ok": False, "wall_s": 0.0}


def _load(chunk: Chunk) -> list[tuple[str, Any]]:
    """(name, Scenario or the exception that stopped it) for every scenario of a chunk."""
    from swarm.scenario import build

    kind, items = chunk
    out: list[tuple[str, Any]] = []
    if kind == "files":
        for f in items:
            try:
                out.append((Path(f).name, build(load_scenario(f))))
            except Exception as exc:  # one bad file is its own failed row
                out.append((Path(f).name, exc))
        return out
    seed, duration, idx = items
    for k in idx:
        name = montecarlo.scenario_name(seed, k) + ".toml"
        try:
            out.append((name, build(parse_scenario(montecarlo.draw_indexed(seed, k, duration)))))
        except Exception as exc:
            out.append((name, exc))
    return out


def run_chunk(mode: str, chunk: Chunk, vehicle: str = "exact") -> list[Row]:
    """Every scenario of one chunk through the exact or the deployed simulator (its vehicles
    responding as ``vehicle``: a key of ``deployed.VEHICLES``): one row each. Runs on a worker
    (a local process or a Dask worker with this package installed)."""
    from swarm.sim import deployed, exact
    from swarm.sim import summary as results

    loaded = _load(chunk)
    rows: dict[str, Row] = {n: _error_row(n, m) for n, m in loaded if isinstance(m, Exception)}
    models = [(n, m) for n, m in loaded if not isinstance(m, Exception)]
    if mode == "exact":
        for n, m in models:
            if (why := exact.cannot_start(m)) is not None:  # an error row, not a long grind
                rows[n] = _error_row(n, ConfigError(n, why))
                continue
            t0 = time.perf_counter()
            try:
                rows[n] = _row(results.summarize(exact.simulate_exact(m)), n,
                               time.perf_counter() - t0)
            except Exception as exc:  # reported, the chunk goes on
                rows[n] = _error_row(n, exc)
    else:
        # one batch shares its control period and its duration
        batches: dict[tuple[float, float], list[tuple[str, Any]]] = {}
        for n, m in models:
            key = (m.scenario.vehicle.control_rate_hz, m.scenario.sim.duration_s)
            batches.setdefault(key, []).append((n, m))
        kept = response_of(vehicle)
        for group in batches.values():
            t0 = time.perf_counter()
            try:
                res = deployed.simulate_deployed_many([m for _, m in group],
                                                      response=deployed.VEHICLES[vehicle])
            except Exception as exc:
                rows.update({n: _error_row(n, exc) for n, _ in group})
                continue
            wall = (time.perf_counter() - t0) / len(group)
            rows.update({n: {**_row(results.summarize(r), n, wall), "vehicle": vehicle,
                             "response": kept}
                         for (n, _), r in zip(group, res)})
    return [rows[n] for n, _ in loaded]


def response_of(vehicle: str) -> dict[str, Any]:
    """The definition of a ``--vehicle`` response (``deployed.VEHICLES``), as its rows keep it:
    a resumed campaign must run what it ran with, not only a response of the same name."""
    from swarm.sim.deployed import VEHICLES

    return dataclasses.asdict(VEHICLES[vehicle])


def _row(s: Row, name: str, wall: float) -> Row:
    s.pop("final_abs_distance_error_m", None)
    s["file"] = name
    s["wall_s"] = wall
    return s


# ---------------------------------------------------------------- the client

def read_results(path: Path) -> list[Row]:
    """The rows of a results.jsonl. A torn last line (a client killed mid-write) is dropped and
    the file cut back to the last whole row; a bad line before the last is a ConfigError."""
    if not path.exists():
        return []
    lines = path.read_bytes().splitlines(keepends=True)
    rows: list[Row] = []
    for n, line in enumerate(lines, start=1):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or "file" not in row:
                raise ValueError("not a row")
        except ValueError as exc:  # JSONDecodeError included
            if n < len(lines):
                raise ConfigError(str(path), f"line {n} is not a result row ({exc}); move the "
                                             "file away to start the campaign afresh") from None
            with open(path, "r+b") as fh:
                fh.truncate(sum(len(x) for x in lines[:-1]))
            break
        rows.append(row)
    return rows


class _Interrupted(Exception):
    pass


def _on_term(signum, frame) -> None:
    raise _Interrupted()


def _ignore_sigint() -> None:
    """In a local worker: Ctrl-C is the client's to handle (it keeps what finished)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _local(mode: str, chunks: list[Chunk], jobs: int,
           vehicle: str) -> Iterator[tuple[Chunk, Any]]:
    """(chunk, rows or the exception) as each finishes, in this machine's processes."""
    pool = ProcessPoolExecutor(max_workers=jobs, initializer=_ignore_sigint)
    try:
        pending: dict[Future, Chunk] = {pool.submit(run_chunk, mode, c, vehicle): c
                                        for c in chunks}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                c = pending.pop(f)
                exc = f.exception()
                yield c, (exc if exc is not None else f.result())
    except BaseException:
        # interrupted: stop the workers now rather than wait for their chunks (whose rows
        # a resumed run computes again, the same)
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(mode: str, chunks: list[Chunk], address: str,
          vehicle: str) -> Iterator[tuple[Chunk, Any]]:
    """(chunk, rows or the exception) as each finishes, on a Dask distributed cluster."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ConfigError("--scheduler", "needs Dask's distributed package: pip install "
                                         "'swarm-enclose[cluster]'") from None
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ConfigError("--scheduler", f"no Dask scheduler at {address}: {exc}") from None
    try:
        futures = {client.submit(run_chunk, mode, c, vehicle, pure=False): c for c in chunks}
        try:
            for f in as_completed(futures):
                exc = f.exception()
                yield futures[f], (exc if exc is not None else f.result())
        finally:
            client.cancel(list(futures))
    finally:
        client.close()


def run(folder: Path, mode: str, out: Path, jobs: int = 2, scheduler: str | None = None,
        chunk: int | None = None,
        progress: Callable[[int, int, int, float], None] | None = None,
        vehicle: str = "exact") -> tuple[list[Row], bool]:
    """Run the campaign in folder into out (results.jsonl, then report.txt and report.png);
    (every row, whether it was interrupted). ``vehicle``: how the deployed simulator's
    vehicles respond (``deployed.VEHICLES``); a resumed campaign keeps the one it ran with."""
    from swarm.sim.deployed import VEHICLES

    if vehicle not in VEHICLES:
        raise ConfigError("--vehicle", f"one of {', '.join(VEHICLES)}, got {vehicle!r}")
    src = open_source(folder)
    size = chunk or default_chunk(mode, src.size)
    out.mkdir(parents=True, exist_ok=True)
    path = out / RESULTS
    before = read_results(path)
    ran = {r.get("vehicle", "exact") for r in before if "error" not in r}
    if mode == "deployed" and ran - {vehicle}:
        raise ConfigError("--vehicle", f"{path} was run with --vehicle {', '.join(sorted(ran))}: "
                                       f"resume it with that, or use another --out")
    # rows from before the definitions were kept: only the exact unicycle never changed
    now_def = response_of(vehicle)
    kept = [r.get("response", now_def if vehicle == "exact" else None)
            for r in before if "error" not in r]
    if mode == "deployed" and any(k != now_def for k in kept):
        raise ConfigError("--vehicle", f"{path} was run with another definition of --vehicle "
                                       f"{vehicle} (an older release's): use another --out")
    done = {r.get("file") for r in before}
    todo = [(c, names) for c, names in src.chunks(size, mode == "deployed")
            if not all(n in done for n in names)]
    names_of = {c: names for c, names in todo}
    t0, interrupted, before = time.perf_counter(), False, len(done)
    old = signal.signal(signal.SIGTERM, _on_term)
    try:
        with open(path, "a", encoding="utf-8") as fh:
            chunks = [c for c, _ in todo]
            work = (_dask(mode, chunks, scheduler, vehicle) if scheduler
                    else _local(mode, chunks, jobs, vehicle))
            for c, got in work:
                rows = got if isinstance(got, list) else [
                    _error_row(n, f"chunk failed: {type(got).__name__}: {got}")
                    for n in names_of[c]]
                for r in rows:
                    if r["file"] not in done:
                        done.add(r["file"])
                        fh.write(json.dumps(r) + "\n")
                fh.flush()
                if progress:
                    progress(len(done), src.size, len(done) - before, time.perf_counter() - t0)
    except (KeyboardInterrupt, _Interrupted):
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, old)
    rows = read_results(path)
    if not interrupted:
        _report(rows, out, time.perf_counter() - t0)
    return rows, interrupted


def _report(rows: list[Row], out: Path, wall: float) -> None:
    from swarm.sim import plot

    rows = sorted(rows, key=lambda r: r["file"])
    text = montecarlo.report_text(rows) + f"\n\nbatch wall time {wall:.1f} s"
    (out / "report.txt").write_text(text + "\n", encoding="utf-8")
    plot.campaign(rows, out / "report.png")
    print(text)


def progress_bar(done: int, total: int, new: int, elapsed: float) -> None:
    """One line on stderr, redrawn: done of total (``new`` of them in this run), elapsed and
    the time left at this run's rate."""
    width = 30
    filled = int(width * done / max(total, 1))
    eta = elapsed / max(new, 1) * (total - done)
    sys.stderr.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} "
                     f"{elapsed:6.1f}s elapsed, ~{eta:5.0f}s left")
    sys.stderr.flush()
