"""The ``swarm`` command: errors map to exit codes (0 go, 1 no-go, 2 bad input)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from swarm.errors import ConfigError, SwarmError

EXIT_OK, EXIT_NOGO, EXIT_USAGE = 0, 1, 2


def _cmd_check(args: argparse.Namespace) -> int:
    from swarm import check
    from swarm.config import load_scenario
    from swarm.scenario import build

    model = build(load_scenario(args.config))
    rep = check.run_checks(model, mode=args.mode)
    print(check.render(rep))
    return EXIT_OK if rep.go else EXIT_NOGO


def _cmd_sim(args: argparse.Namespace) -> int:
    from swarm import results, sim
    from swarm.config import load_scenario
    from swarm.scenario import build

    model = build(load_scenario(args.config))
    if args.duration is not None and args.duration <= 0:
        raise ConfigError("--duration", f"must be positive, got {args.duration:g}")
    if args.mode == "exact":
        res = sim.simulate_exact(model, args.duration)
    else:
        from swarm import deployed_sim

        res = deployed_sim.simulate_deployed(model, args.duration, seed=args.seed)
    summary = results.summarize(res)
    results.write_outputs(res, args.out, summary)
    if args.plots:
        from swarm import plot

        plot.write_figures(res, args.out)
    keys = ("mode", "completed", "hard_constraints_ok", "min_hard_margin_m", "funnel_ok",
            "final_max_abs_distance_error_m", "max_abs_heading_error_deg",
            "heading_settle_time_s", "final_max_velocity_error_mps", "converged")
    extra = ("funnel_relaxed_s", "saturated_fraction", "fallback_count")
    for k in keys + tuple(x for x in extra if x in summary):
        print(f"{k:32s} {json.dumps(summary[k])}")
    if res.message:
        print(f"note: {res.message}")
    print(f"wrote {Path(args.out) / 'summary.json'}")
    return EXIT_OK if summary["hard_constraints_ok"] else EXIT_NOGO


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from swarm import montecarlo

    if args.count < 1:
        raise ConfigError("--count", f"must be at least 1, got {args.count}")
    paths = montecarlo.generate(args.count, args.seed, Path(args.out), args.duration)
    print(f"wrote {len(paths)} scenarios to {args.out}")
    return EXIT_OK


def _cmd_batch(args: argparse.Namespace) -> int:
    from swarm import montecarlo

    rows = montecarlo.run_batch(Path(args.folder), args.mode, Path(args.out), args.jobs)
    bad = [r for r in rows if not r.get("hard_constraints_ok")]
    return EXIT_OK if not bad else EXIT_NOGO


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="swarm", description="Target-enclosing swarm stack.")
    sub = ap.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("check", help="go/no-go report for a scenario config")
    c.add_argument("config")
    c.add_argument("--mode", choices=("exact", "deployed"), default="exact",
                   help="deployed: initial heading errors beyond the bound are recovered")
    c.set_defaults(func=_cmd_check)

    mc = sub.add_parser("montecarlo", help="write random feasible scenarios as TOML")
    mc.add_argument("--count", type=int, required=True)
    mc.add_argument("--seed", type=int, default=0)
    mc.add_argument("--out", required=True)
    mc.add_argument("--duration", type=float, default=60.0)
    mc.set_defaults(func=_cmd_montecarlo)

    bt = sub.add_parser("batch", help="run every scenario in a folder; results.jsonl + report")
    bt.add_argument("folder")
    bt.add_argument("--mode", choices=("exact", "deployed"), default="deployed")
    bt.add_argument("--out", required=True)
    bt.add_argument("--jobs", type=int, default=2, help="worker processes")
    bt.set_defaults(func=_cmd_batch)

    s = sub.add_parser("sim", help="simulate a scenario (exact law or deployed controller)")
    s.add_argument("config")
    s.add_argument("--mode", choices=("exact", "deployed"), default="exact")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--duration", type=float, default=None, help="seconds (default: sim.duration)")
    s.add_argument("--plots", action="store_true", help="also write the paper's figures as PNG")
    s.add_argument("--seed", type=int, default=0, help="seed of the sensing noise (deployed)")
    s.set_defaults(func=_cmd_sim)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(argv)
    except SystemExit as exc:  # argparse already printed the usage line
        return EXIT_USAGE if exc.code else EXIT_OK
    try:
        return int(args.func(args))
    except ConfigError as exc:
        print(f"swarm: config error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except SwarmError as exc:
        print(f"swarm: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return 130
