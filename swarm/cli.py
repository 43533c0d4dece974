"""The ``swarm`` command: errors map to exit codes (0 go, 1 no-go, 2 bad input)."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

from swarm import argtypes as num
from swarm.errors import ConfigError, SwarmError

EXIT_OK, EXIT_NOGO, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def _cmd_check(args: argparse.Namespace) -> int:
    from swarm import check
    from swarm.config import load_scenario
    from swarm.scenario import build

    sc = load_scenario(args.config)
    if args.gnss:
        from swarm.config import with_gnss_preset

        sc = with_gnss_preset(sc, args.gnss)
    model = build(sc)
    rep = check.run_checks(model, mode=args.mode)
    print(check.render(rep))
    return EXIT_OK if rep.go else EXIT_NOGO


def _cmd_sim(args: argparse.Namespace) -> int:
    from swarm.config import load_scenario
    from swarm.scenario import build
    from swarm.sim import exact as sim
    from swarm.sim import exact_kernel
    from swarm.sim import summary as results

    model = build(load_scenario(args.config))
    if args.mode == "exact" and (why := sim.cannot_start(model)) is not None:
        raise ConfigError(args.config, why)
    # a folder that cannot be written fails now, not after a long run (or the kernel's build)
    Path(args.out).mkdir(parents=True, exist_ok=True)
    if args.mode == "exact":
        integrator = sim.resolve_integrator(args.integrator or model.scenario.sim.integrator)
        if integrator == "dop853" and exact_kernel.needs_build():
            print(f"swarm: compiling the exact simulator once (about 20 s) into "
                  f"{exact_kernel.cache_dir()}", file=sys.stderr)
        res = sim.simulate_exact(model, args.duration, integrator)
    else:
        from swarm.core import kernels
        from swarm.sim import deployed as deployed_sim

        if kernels.will_build():
            print("swarm: compiling the onboard core's kernels once (about 25 s) into "
                  f"{kernels.MODULE.cache_dir()}", file=sys.stderr)
        res = deployed_sim.simulate_deployed(model, args.duration, seed=args.seed)
    summary = results.summarize(res)
    results.write_outputs(res, args.out, summary)
    if args.plots:
        from swarm.sim import plot

        plot.write_figures(res, args.out)
    keys = ("mode", "completed", "hard_constraints_ok", "min_hard_margin_m", "funnel_ok",
            "final_max_abs_distance_error_m", "max_abs_heading_error_deg",
            "heading_settle_time_s", "final_max_velocity_error_mps",
            "window_max_rms_distance_error_m", "window_max_rms_heading_error_deg", "converged",
            "min_vehicle_distance_m", "collision_free")
    extra = ("funnel_relaxed_s", "saturated_fraction", "fallback_count")
    for k in keys + tuple(x for x in extra if x in summary):
        print(f"{k:32s} {json.dumps(summary[k])}")
    if res.message:
        print(f"note: {res.message}")
    print(f"wrote {Path(args.out) / 'summary.json'}")
    return EXIT_OK if summary["hard_constraints_ok"] and summary["collision_free"] else EXIT_NOGO


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    from swarm import campaign
    from swarm.sim import montecarlo

    if args.count < 1:
        raise ConfigError("--count", f"must be at least 1, got {args.count}")
    if args.seed < 0:
        raise ConfigError("--seed", f"must be >= 0, got {args.seed}")
    if args.lazy:
        p = campaign.write_lazy(Path(args.out), args.seed, args.count, args.duration)
        print(f"wrote {p}: {args.count} scenarios, drawn where they run (swarm batch "
              f"{args.out})")
        return EXIT_OK
    paths = montecarlo.generate(args.count, args.seed, Path(args.out), args.duration)
    print(f"wrote {len(paths)} scenarios to {args.out}")
    return EXIT_OK


def _cmd_batch(args: argparse.Namespace) -> int:
    from swarm import campaign

    if args.chunk is not None and args.chunk < 1:
        raise ConfigError("--chunk", f"must be at least 1, got {args.chunk}")
    if args.vehicle != "exact" and args.mode != "deployed":
        raise ConfigError("--vehicle", "a vehicle response is for --mode deployed (the exact "
                                       "simulator integrates the paper's unicycles)")
    out = Path(args.out)
    before = len(campaign.read_results(out / campaign.RESULTS))
    if before:
        sys.stderr.write(f"resuming: {before} already done in {out / campaign.RESULTS}\n")
    rows, interrupted = campaign.run(Path(args.folder), args.mode, out, args.jobs,
                                     args.scheduler, args.chunk, campaign.progress_bar,
                                     args.vehicle)
    sys.stderr.write("\n")
    if interrupted:
        sys.stderr.write(f"interrupted: {len(rows)} scenarios in {out / campaign.RESULTS}; run "
                         f"the same command again to go on from there\n")
        return EXIT_INTERRUPTED
    # a broken limit, a collision or a scenario that did not run: not a passing campaign
    bad = [r for r in rows if not r.get("hard_constraints_ok") or r.get("collision_free") is False]
    return EXIT_OK if not bad else EXIT_NOGO


def _zenoh_arg(args: argparse.Namespace):
    from swarm.mesh.zenoh_mesh import FileConfig, peer_config

    if args.zenoh:
        if args.listen or args.connect:
            return FileConfig(args.zenoh, args.listen, args.connect)
        return args.zenoh

    return peer_config(args.listen or ["tcp/127.0.0.1:0"], args.connect or [])


def _cmd_agent(args: argparse.Namespace) -> int:
    import logging

    from swarm.config import load_scenario
    from swarm.field.agent import Agent, AgentOptions

    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s swarm-agent %(message)s")
    from swarm.field.pki import read_signing_key

    key = read_signing_key(args.signing_key) if args.signing_key else None
    scenario = load_scenario(args.config)
    if not 1 <= args.agent <= scenario.formation.n_agents:
        raise ConfigError("--agent", f"must be in 1..{scenario.formation.n_agents} (the "
                                     f"scenario's agents), got {args.agent}")
    opt = AgentOptions(scenario, args.agent, args.vehicle, _zenoh_arg(args),
                       args.backend, args.sysid, key, args.record, baud=args.baud,
                       clock_offset_s=args.inject_clock_offset,
                       stall=tuple(args.inject_stall) if args.inject_stall else None,
                       overload=tuple(args.inject_overload) if args.inject_overload else None,
                       kind=args.kind, tlog=args.tlog, gcs=args.gcs, faults=args.faults)
    return Agent(opt).run()


def _cmd_target(args: argparse.Namespace) -> int:
    import logging

    from swarm.config import load_scenario
    from swarm.field import target_source

    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format="%(asctime)s swarm-target %(message)s")
    return target_source.run(load_scenario(args.config), _zenoh_arg(args), args.rate,
                             args.noise, args.dropout, args.seed, args.source, args.sysid,
                             args.baud)


def _cmd_command(args: argparse.Namespace) -> int:
    from swarm.field import command

    name, expected = command.expected_agents(args.config)
    name = args.swarm or name
    if not name:
        raise ConfigError("--swarm", "give the swarm's name (--swarm) or its scenario (--config)")
    ok, answers = command.send(name, _zenoh_arg(args), args.action, args.agent or 0, expected,
                               args.timeout, args.lead)
    print(command.render(args.action, ok, answers))
    return EXIT_OK if ok else EXIT_NOGO


def _per_vehicle(raw: list[list[str]], option: str, parse, what: str = "") -> list[tuple]:
    """``OPTION I VALUE`` pairs (repeatable): (vehicle number, parse(VALUE)); a ConfigError
    naming the option for a bad one."""
    out = []
    for i, value in raw:
        if not i.isdigit():
            raise ConfigError(option, f"expected a vehicle number, got {i!r}")
        try:
            out.append((int(i), parse(value)))
        except (ValueError, argparse.ArgumentTypeError) as exc:
            raise ConfigError(option, f"{what}{exc}") from None
    return out


def _gnss_faults(raw: list[list[str]]) -> list[tuple[int, str]]:
    from swarm.gnss import parse_fault

    def checked(text: str) -> str:
        parse_fault(text)  # a ValueError naming the fault
        return text

    return _per_vehicle(raw, "--gnss-fault", checked)


def _cold_starts(raw: list[list[str]]) -> list[tuple[int, float]]:
    return _per_vehicle(raw, "--cold-start", num.nonneg, "seconds to the first fix: ")


def _cmd_sitl(args: argparse.Namespace) -> int:
    from swarm.field import sitl

    if args.battery_drain and args.battery_drain[0] != int(args.battery_drain[0]):
        raise ConfigError("--battery-drain", f"expected a vehicle number and a rate, got "
                                             f"{args.battery_drain}")
    s = sitl.run(sitl.SitlOptions(args.config, args.duration, Path(args.out), args.plots,
                                  args.autopilot, args.kill_agent, args.kill_at,
                                  args.takeover, args.takeover_at,
                                  stall=_fault(args.stall), sigstop=_fault(args.sigstop),
                                  bundles=args.bundles, start=not args.no_start,
                                  external=_externals(args.vehicle), end=args.end,
                                  battery_drain=(int(args.battery_drain[0]),
                                                 args.battery_drain[1])
                                  if args.battery_drain else None,
                                  mock_params=args.mock_param, deafen=_fault(args.deafen),
                                  target=args.target, target_config=args.target_config,
                                  gnss=args.gnss, gnss_faults=_gnss_faults(args.gnss_fault),
                                  cold_starts=_cold_starts(args.cold_start),
                                  progress=lambda line: print(f"sitl: {line}", file=sys.stderr,
                                                              flush=True),
                                  netns=args.netns, allow_late=args.allow_late))
    for k in ("hard_constraints_ok", "min_hard_margin_m", "min_vehicle_distance_m",
              "collision_free", "final_max_abs_distance_error_m", "final_max_velocity_error_mps",
              "all_stopped_within_s", "recorded_messages"):
        if k in s:
            print(f"{k:32s} {json.dumps(s.get(k))}")
    print(f"wrote {Path(args.out) / 'summary.json'}")
    print(sitl_verdict(s, args.no_start))
    if s.get("interrupted"):
        return EXIT_INTERRUPTED
    return EXIT_OK if s["hard_constraints_ok"] and s.get("collision_free", True) else EXIT_NOGO


NETNS_HELP = ("each vehicle (agent and mock) in a network namespace of its own, joined by veth "
              "links (root): real partitions and packet loss")


def _cmd_chaos(args: argparse.Namespace) -> int:
    from swarm.field import chaos

    report = chaos.run(args.config, args.plan, Path(args.out),
                       progress=lambda line: print(f"chaos: {line}", file=sys.stderr,
                                                   flush=True), netns=args.netns)
    for r in report["invariants"]:
        who = f"{r['fault']}: " if "fault" in r else ""
        print(f"{'ok  ' if r['ok'] else 'FAIL'} {who}{r['invariant']} ({r['detail']})")
    print(f"wrote {Path(args.out) / 'chaos.json'}")
    if report.get("interrupted"):
        return EXIT_INTERRUPTED
    failed = [r for r in report["invariants"] if not r["ok"]]
    print(f"verdict: {'every invariant held' if not failed else f'{len(failed)} FAILED'}")
    return EXIT_OK if report["ok"] else EXIT_NOGO


MISSED_SHARE_LATE = 0.01  # a run whose agents missed more of their periods ran late


def sitl_verdict(s: dict, idle: bool = False) -> str:
    """One line: did the run keep its limits and converge, and if not, why."""
    from swarm.sim.summary import CONVERGED_DISTANCE_M, CONVERGED_HEADING_RAD

    CONVERGED_HEADING_DEG = math.degrees(CONVERGED_HEADING_RAD)
    if s.get("hard_constraints_ok") is None:
        return f"verdict: no result ({s.get('message', 'interrupted')})"
    head = "INTERRUPTED, " if s.get("interrupted") else ""
    late = _not_real_time(s) + ("" if idle else _never_drove(s))
    if not s["hard_constraints_ok"]:
        why = s.get("first_violation") or s.get("message") or "see summary.json"
        return f"verdict: {head}FAILED: a hard limit was broken: {why}{late}"
    if s.get("collision_free") is False:
        return (f"verdict: {head}FAILED: a collision: vehicles {s['closest_vehicles']} came "
                f"within {s['min_vehicle_distance_m']:.2f} m at t = {s['closest_at_s']:.2f} s "
                f"(collision distance {s['collision_distance_m']:g} m){late}")
    if idle:
        return f"verdict: {head}idle run (--no-start): every limit kept"
    err = s.get("window_max_rms_distance_error_m")
    head_deg = s.get("window_max_rms_heading_error_deg")
    over = f"over the last {s.get('window_s', 0.0):g} s"
    if s.get("converged"):
        return (f"verdict: {head}converged: every limit kept; {over}, RMS distance errors <= "
                f"{_fmt(err, 3)} m, RMS headings <= {_fmt(head_deg, 1)} deg{_never_drove(s)}")
    return (f"verdict: {head}limits kept but NOT converged (wants RMS distance errors < "
            f"{CONVERGED_DISTANCE_M:g} m and RMS headings < {CONVERGED_HEADING_DEG:g} deg "
            f"{over}): largest RMS distance error {_fmt(err, 3)} m{_trailing(s)}, largest RMS "
            f"heading error {_fmt(head_deg, 1)} deg{late}")


TRAIL_SLACK_M = 0.1  # the target's estimated speed sets the turn-around reserve: its noise


def _trailing(s: dict) -> str:
    """'' or why the largest distance error may be no fault: it is on a target edge, within
    where a vehicle trailing the target at its top speed settles beyond d* (swarm check)."""
    lag, edge = s.get("trail_lag_m"), s.get("window_worst_edge")
    err = s.get("window_max_rms_distance_error_m")
    if not lag or not edge or not edge.endswith("_0") or err is None or \
            err > lag + TRAIL_SLACK_M:
        return ""
    return (f" (on {edge}, a target edge: a vehicle trailing the target at its top speed "
            f"settles up to {lag:.3f} m beyond d*, swarm check; it closes as the target "
            f"slows)")


def _never_drove(s: dict) -> str:
    """'' or which agents never reached RUNNING (an engage the autopilot refused, a start they
    never heard): the swarm went on without them, and a limit they broke standing still is
    their absence, not the law's."""
    idle = sorted((i for i, ph in (s.get("phases") or {}).items() if "running" not in ph),
                  key=int)
    if not idle:
        return ""
    logs = ", ".join(f"logs/agent_{i}.log" for i in idle)
    return (f"; agent{'s' if len(idle) > 1 else ''} {', '.join(idle)} never drove (never "
            f"RUNNING: why is in {logs})")


def _not_real_time(s: dict) -> str:
    """'' or why the run's machine did not hold real time (its figures), for the verdict: a
    starved machine misses control periods, and a vehicle whose period was missed stops (the
    link's watchdog)."""
    from swarm.field.capacity import STEAL_LIMIT

    missed, steal = s.get("missed_period_share"), s.get("host_steal")
    held = s.get("host_throttled")
    if (missed or 0.0) <= MISSED_SHARE_LATE and (steal or 0.0) <= STEAL_LIMIT and \
            (held or 0.0) <= STEAL_LIMIT:
        return ""
    parts = [f"{missed:.1%} of the control periods missed" if missed is not None else "",
             f"{steal:.0%} of the CPU taken by the host (steal)" if steal is not None else "",
             f"held back {held:.0%} of the time by a CPU quota (cgroup throttling)"
             if held else ""]
    return f"; this machine did not hold real time: {', '.join(p for p in parts if p)}"


def _fmt(x: float | None, nd: int) -> str:
    return "unknown" if x is None else f"{x:.{nd}f}"


def _externals(items: list[str]) -> dict[int, str]:
    """--vehicle I=URL options as {agent: url}."""
    out = {}
    for it in items:
        i, sep, url = it.partition("=")
        if not sep or not i.strip().isdigit() or not url.strip():
            raise ConfigError("--vehicle", f"expected I=URL (e.g. 2=udpin:127.0.0.1:14560), "
                                           f"got {it!r}")
        out[int(i)] = url.strip()
    return out


def _fault(values: list[float] | None) -> tuple[int, float, float] | None:
    """(agent, first time s, second time s) of a --stall or --sigstop option."""
    if values is None:
        return None
    if values[0] != int(values[0]) or values[0] < 1 or min(values[1:]) < 0:
        raise ConfigError("--stall/--sigstop/--deafen",
                          f"expected an agent number and two durations, got {values}")
    return int(values[0]), values[1], values[2]


def _cmd_monitor(args: argparse.Namespace) -> int:
    from swarm.field import monitor

    if args.write_layout:
        if not args.config:
            raise SwarmError("--write-layout needs --config")
        from swarm.config import load_scenario
        from swarm.field.foxglove_view import layout
        from swarm.scenario import build

        text = json.dumps(json.loads(layout(build(load_scenario(args.config)))), indent=1)
        Path(args.write_layout).write_text(text + "\n", encoding="utf-8")
        print(f"wrote {args.write_layout}")
        return EXIT_OK
    name = args.swarm
    if args.config and not name:
        from swarm.config import load_scenario

        name = load_scenario(args.config).name
    return monitor.run(name or "paper-field", _zenoh_arg(args), args.once, args.config,
                       args.foxglove, args.foxglove_host, args.mcap)


def _cmd_keys(args: argparse.Namespace) -> int:
    from swarm.field import pki

    if args.keys_cmd == "provision":
        return _provision(args)
    if args.keys_cmd == "renew":
        for b in args.bundles:
            r = pki.renew(Path(args.keys), Path(b), args.days or pki.CERT_VALID_DAYS)
            print(f"renewed {r['name']} in {b}: valid until {r['not_after']:%Y-%m-%d %H:%M} UTC "
                  f"(new TLS key; the MAVLink key is unchanged). Copy {r['cert'].name} and "
                  f"{r['key'].name} to the vehicle and restart its agent.")
        return EXIT_OK
    d = Path(args.dir)
    if args.keys_cmd == "init":
        print(f"wrote {pki.init_ca(d, args.fleet)} (the CA key stays in {d}, owner-only)")
    else:
        if args.agent is not None and len(args.names) != 1:
            raise ConfigError("--agent", "one agent number names one vehicle: give one name")
        for name in args.names:
            paths = pki.issue(d, name, args.address or [],
                              valid_days=args.days or pki.CERT_VALID_DAYS, agent=args.agent)
            print(f"issued {name}: {paths['cert']} (+ private key and MAVLink signing key, "
                  f"owner-only)")
    return EXIT_OK


def _provision(args: argparse.Namespace) -> int:
    """``swarm keys provision BUNDLE``: the bundle's MAVLink key into its ArduPilot autopilot."""
    from swarm.field.pki import read_signing_key
    from swarm.field.preflight import read_env
    from swarm.vehicle.mavlink_link import provision_signing

    b = Path(args.bundle)
    env = read_env(b / "agent.env")
    key_path = b / "mavlink.key"
    if not key_path.exists():
        raise ConfigError(str(key_path), "this bundle has no MAVLink signing key (backend "
                                         "mavsdk or an unsecured fleet)")
    url = args.vehicle or env["SWARM_VEHICLE"]
    fl_name = provision_signing(url, int(env["SWARM_SYSID"]), read_signing_key(key_path),
                                int(env.get("SWARM_BAUD", "57600")))
    print(f"{b.name}: signing key provisioned into the {fl_name} autopilot on {url}; a signed "
          f"request was answered. Unsigned commands are now refused on every port but USB.")
    return EXIT_OK


def _cmd_deploy(args: argparse.Namespace) -> int:
    from swarm.field import fleet

    f = fleet.load_fleet(args.fleet)
    bundles = fleet.render(f, Path(args.out), Path(args.keys) if args.keys else None,
                           args.install_prefix)
    for b in bundles:
        print(f"bundle {b}")
    print(f"{len(bundles)} bundles; mesh {'mTLS + ACL' if f.secure else 'UNSECURED (tcp)'}")
    return EXIT_OK


def _cmd_preflight(args: argparse.Namespace) -> int:
    from swarm.field import preflight

    if args.fleet:
        if not args.zenoh:
            raise ConfigError("--zenoh", "with --fleet, give the operator's Zenoh config "
                                         "(bundles/operator/zenoh.json5)")
        go, rows = preflight.run_fleet(Path(args.fleet), args.zenoh)
    elif args.bundle:
        go, rows = preflight.run(Path(args.bundle), args.wait, args.max_offset,
                                 args.max_jitter, install_fence=args.install_fence,
                                 apply_params=args.apply_params)
    else:
        raise ConfigError("preflight", "give a BUNDLE folder or --fleet FLEET")
    print(preflight.render(go, rows))
    return EXIT_OK if go else EXIT_NOGO


def _cmd_replay(args: argparse.Namespace) -> int:
    from swarm.field import replay

    res = replay.replay(Path(args.run), args.agent, args.config)
    if args.config:
        out = Path(args.out or Path(args.run) / f"whatif_agent_{args.agent}")
        paths = replay.write_whatif(res, out, Path(args.config).name)
        print(f"agent {res.agent}: {res.steps} steps replayed with {args.config}; "
              f"wrote {', '.join(str(p) for p in paths)}")
        return EXIT_OK
    print(f"agent {res.agent}: {res.steps} steps replayed, {res.mismatches} setpoint "
          f"mismatches" + (f"; first: {res.first_mismatch}" if res.first_mismatch else ""))
    return EXIT_OK if res.mismatches == 0 and res.steps > 0 else EXIT_NOGO


def _cmd_router(args: argparse.Namespace) -> int:
    import signal
    import threading

    from swarm.mesh.zenoh_mesh import ZenohMesh

    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *a: done.set())
    signal.signal(signal.SIGINT, lambda *a: done.set())
    cfg = _zenoh_arg(args)
    if isinstance(cfg, dict):
        cfg["mode"] = "router"
    with ZenohMesh(cfg) as mesh:
        print(f"zenoh router {mesh.session.zid()} running", flush=True)
        done.wait()
    return EXIT_OK


def _add_zenoh(p: argparse.ArgumentParser) -> None:
    p.add_argument("--zenoh", help="Zenoh JSON5 config file (configs/zenoh/, or a bundle's)")
    p.add_argument("--listen", action="append",
                   help="Zenoh listen endpoint, e.g. tcp/127.0.0.1:7447 (repeatable; with "
                        "--zenoh: replaces the file's, e.g. tls/127.0.0.1:0 for a second "
                        "process on the operator's bundle)")
    p.add_argument("--connect", action="append",
                   help="Zenoh peer endpoint (repeatable; with --zenoh: replaces the file's)")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("swarm-enclose")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="swarm", description="Target-enclosing swarm stack.")
    ap.add_argument("--version", action="version", version=f"swarm {_version()}")
    sub = ap.add_subparsers(dest="cmd", required=True)

    c = sub.add_parser("check", help="go/no-go report for a scenario config")
    c.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    c.add_argument("--mode", choices=("exact", "deployed"), default="exact",
                   help="deployed: initial heading errors beyond the bound are recovered")
    c.add_argument("--gnss", choices=("exact", "rtk", "gnss"),
                   help="check for this receiver class instead of the config's [gnss]")
    c.set_defaults(func=_cmd_check)

    mc = sub.add_parser("montecarlo", help="write random feasible scenarios as TOML")
    mc.add_argument("--count", type=int, required=True, help="how many scenarios")
    mc.add_argument("--seed", type=int, default=0, help="seed of the generator")
    mc.add_argument("--out", required=True, help="folder for the scenario files")
    mc.add_argument("--duration", type=num.positive, default=60.0,
                    help="each scenario's duration, s")
    mc.add_argument("--lazy", action="store_true",
                    help="write only campaign.toml: the workers draw each scenario (a 1e6 "
                         "campaign without a million files)")
    mc.set_defaults(func=_cmd_montecarlo)

    bt = sub.add_parser("batch", help="run every scenario in a folder; results.jsonl + report")
    bt.add_argument("folder", help="a campaign: folder of scenario files or a campaign.toml "
                                   "(swarm montecarlo --out)")
    bt.add_argument("--mode", choices=("exact", "deployed"), default="deployed",
                    help="simulator: the paper's law, or every agent's onboard core")
    bt.add_argument("--out", required=True, help="folder for results.jsonl and the report")
    bt.add_argument("--jobs", type=num.integer(1), default=2,
                    help="worker processes (without --scheduler)")
    bt.add_argument("--scheduler", metavar="ADDRESS",
                    help="a Dask distributed scheduler (tcp://host:8786) whose workers run the "
                         "chunks; default: this machine's processes")
    bt.add_argument("--chunk", type=int,
                    help="scenarios per task (default: 1 exact, 100 deployed)")
    bt.add_argument("--vehicle", default="exact",
                    help="deployed mode: how the simulated vehicles respond: exact (the paper's "
                         "unicycle), mock (as mock_vehicle: 0.1 s lag, braking at max_accel, "
                         "turning up to max_turn_accel_deg) or px4-rover (the mock's PX4 rover: "
                         "the turn sent as a bearing, its yaw setpoint slewed at max_turn_rate)")
    bt.set_defaults(func=_cmd_batch)

    ag = sub.add_parser("agent", help="the onboard agent of one vehicle")
    ag.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    ag.add_argument("--agent", type=num.integer(1), required=True, help="agent number 1..N")
    ag.add_argument("--vehicle", required=True,
                    help="autopilot connection: udpin:127.0.0.1:14541, /dev/ttyACM0, ...")
    ag.add_argument("--backend", choices=("pymavlink", "mavsdk"), default="pymavlink",
                    help="vehicle link: pymavlink (every kind) or MAVSDK 4 (PX4 rovers)")
    ag.add_argument("--kind", default=os.environ.get("SWARM_FLAVOUR") or None,
                    help="what the vehicle must be: px4, ardupilot or a whole kind (px4-copter, "
                         "ardupilot-rover, ...); a contradicting HEARTBEAT is refused (env "
                         "SWARM_FLAVOUR)")
    ag.add_argument("--sysid", type=num.SYSID, help="MAVLink system id (default: the agent number)")
    ag.add_argument("--tlog", help="write a telemetry log of the autopilot link (.tlog: "
                                   "mavlogdump.py, MAVExplorer, QGroundControl read it)")
    ag.add_argument("--gcs", default=os.environ.get("SWARM_GCS") or None,
                    help="forward the autopilot link to a ground station, e.g. "
                         "udpout:10.42.0.1:14551 (QGroundControl, MAVProxy; env SWARM_GCS, "
                         "e.g. in the bundle's agent.env)")
    ag.add_argument("--signing-key", default=os.environ.get("SWARM_SIGNING_KEY") or None,
                    help="MAVLink 2 signing key file (pymavlink backend; env SWARM_SIGNING_KEY)")
    ag.add_argument("--baud", type=num.BAUD, default=os.environ.get("SWARM_BAUD", "57600"),
                    help="serial baud rate when --vehicle is a device (env SWARM_BAUD)")
    ag.add_argument("--record", help="write every input and output of the onboard core to this "
                                     "file (for swarm replay)")
    ag.add_argument("--inject-stall", type=num.nonneg, nargs=2, metavar=("AFTER_S", "FOR_S"),
                    help="fault injection for tests: AFTER_S s after driving off, the "
                         "control loop blocks for FOR_S s (the process and its threads live)")
    ag.add_argument("--inject-overload", type=num.nonneg, nargs=2, metavar=("AFTER_S", "FOR_S"),
                    help="fault injection for tests: AFTER_S s after driving off, each "
                         "control period is a random 0 to 1.5 periods late for FOR_S s")
    ag.add_argument("--inject-clock-offset", type=num.finite, default=0.0,
                    help="fault injection for tests: run this agent's clock ahead by S seconds")
    ag.add_argument("--faults", metavar="FILE",
                    help="fault injection for swarm chaos: a JSON file (mesh delay and loss, "
                         "sources not heard, a clock jump) read again whenever it changes")
    ag.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING or ERROR")
    _add_zenoh(ag)
    ag.set_defaults(func=_cmd_agent)

    tg = sub.add_parser("target", help="publish the target's position: a tracker over "
                                       "MAVLink or NMEA, or the configured motion")
    tg.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    tg.add_argument("--source", default="script",
                    help="script (the configured motion), mavlink:URL (with --sysid) or "
                         "nmea:udp:HOST:PORT | nmea:tcp:HOST:PORT | nmea:DEVICE")
    tg.add_argument("--sysid", type=num.SYSID, help="the tracker's MAVLink system id")
    tg.add_argument("--baud", type=num.BAUD, default=57600, help="serial MAVLink baud rate")
    tg.add_argument("--rate", type=num.positive, default=10.0,
                    help="Hz (script; mavlink requests it)")
    tg.add_argument("--noise", type=num.nonneg, default=0.0, help="script: position noise std, m")
    tg.add_argument("--dropout", type=num.share, default=0.0,
                    help="script: fraction of samples not sent")
    tg.add_argument("--seed", type=int, default=0, help="script: seed of the noise")
    tg.add_argument("--log-level", default="INFO", help="DEBUG, INFO, WARNING or ERROR")
    _add_zenoh(tg)
    tg.set_defaults(func=_cmd_target)

    cm = sub.add_parser("command", help="the operator's command to the swarm, with every "
                                        "agent's acknowledgement")
    cm.add_argument("action", choices=("start", "hold", "land", "rtl", "stop", "estop"),
                    help="what the agents do (docs/field-guide.md, step 9)")
    cm.add_argument("--agent", type=num.integer(1), help="only this agent (default: all)")
    cm.add_argument("--config", help="the scenario: its name, and agents 1..N must all answer")
    cm.add_argument("--swarm", help="the swarm's name (without --config: the agents alive on "
                                    "the mesh must answer)")
    cm.add_argument("--timeout", type=num.positive, default=5.0, help="s to wait for the answers")
    cm.add_argument("--lead", type=num.nonneg, default=1.5,
                    help="start: scenario time 0 this many s after sending")
    _add_zenoh(cm)
    cm.set_defaults(func=_cmd_command)

    si = sub.add_parser("sitl", help="the whole swarm locally against mock vehicles")
    si.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    si.add_argument("--duration", type=num.positive, default=60.0, help="seconds after the start")
    si.add_argument("--out", required=True, help="output folder (summary, recording, logs)")
    si.add_argument("--plots", action="store_true", help="also write the figures as PNG")
    si.add_argument("--autopilot", default="px4",
                    help="the mocks' autopilot: px4, ardupilot, mixed (alternating, agent 1 "
                         "px4) or a comma-separated list, one per agent")
    si.add_argument("--vehicle", action="append", default=[], metavar="I=URL",
                    help="agent I flies the external MAVLink vehicle at URL (a real "
                         "autopilot's SITL, a bench vehicle) instead of a started mock "
                         "(repeatable)")
    si.add_argument("--end", choices=("land", "rtl", "hold"), default="land",
                    help="at the end: land (copters land, rovers stop and disarm), rtl, or hold")
    si.add_argument("--battery-drain", type=num.nonneg, nargs=2, metavar=("I", "PCT_PER_MIN"),
                    help="fault injection: vehicle I's battery drains this fast")
    si.add_argument("--mock-param", action="append", default=[], metavar="NAME=VALUE",
                    help="an autopilot parameter of every mock (repeatable), e.g. "
                         "COM_LOW_BAT_ACT=3")
    si.add_argument("--deafen", type=num.nonneg, nargs=3, metavar=("I", "AT_S", "FOR_S"),
                    help="fault injection: a one-way link: mock I hears nothing from AT_S s "
                         "for FOR_S s while it still sends (SIGUSR2 to it)")
    si.add_argument("--target", choices=("mock", "script"), default="mock",
                    help="mock: a tracker mock vehicle drives the target's motion and the "
                         "target source reads it over MAVLink (default); script: swarm target "
                         "publishes the configured motion")
    si.add_argument("--target-config", help="the tracker mock drives this scenario's target "
                                            "motion instead (a target that leaves the plan)")
    si.add_argument("--netns", action="store_true", help=NETNS_HELP)
    si.add_argument("--allow-late", action="store_true",
                    help="run even when this machine cannot hold the swarm in real time (the "
                         "check at start: swarm.field.capacity)")
    si.add_argument("--gnss", choices=("exact", "rtk", "gnss"),
                    help="every mock's receiver (default: the scenario's [gnss] preset)")
    si.add_argument("--gnss-fault", nargs=2, action="append", default=[],
                    metavar=("I", "FAULT"),
                    help="vehicle I's receiver fault, KIND[:VALUES]@AT+FOR in seconds after "
                         "it armed: glitch:DX,DY | degrade:H_ACC | loss (repeatable)")
    si.add_argument("--cold-start", nargs=2, action="append", default=[],
                    metavar=("I", "S"),
                    help="vehicle I's autopilot has no GNSS fix for its first S seconds (a cold "
                         "start: its agent waits for the fix, the swarm starts once it is up; "
                         "repeatable)")
    si.add_argument("--kill-agent", type=int, help="fault injection: SIGKILL this agent ...")
    si.add_argument("--kill-at", type=num.nonneg, default=10.0, help="... this many seconds in")
    si.add_argument("--takeover", type=int, help="fault injection: the pilot of vehicle I "
                                                  "switches to manual (SIGUSR1 to its mock) ...")
    si.add_argument("--takeover-at", type=num.nonneg, default=10.0, help="... this many seconds in")
    si.add_argument("--stall", type=num.nonneg, nargs=3, metavar=("I", "AFTER_S", "FOR_S"),
                    help="fault injection: agent I's control loop blocks FOR_S s, AFTER_S s "
                         "after it starts running (its process and threads live)")
    si.add_argument("--sigstop", type=num.nonneg, nargs=3, metavar=("I", "AT_S", "FOR_S"),
                    help="fault injection: SIGSTOP agent I AT_S s in, SIGCONT FOR_S s later")
    si.add_argument("--no-start", action="store_true",
                    help="leave the swarm idle (no start command): for preflight")
    si.add_argument("--bundles", help="run the processes of rendered bundles (secured mesh); "
                                      "render with --install-prefix pointing at them")
    si.set_defaults(func=_cmd_sitl)

    ch = sub.add_parser("chaos", help="one SITL run with a plan of faults (kill, freeze, "
                                      "stall, overload, one-way link, takeover, GNSS glitch, "
                                      "target loss, flood, partition, mesh burst, clock jump, "
                                      "low battery) and invariants checked per fault")
    ch.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    ch.add_argument("--plan", default=str(Path(__file__).resolve().parent.parent / "configs" /
                                          "chaos" / "default.toml"),
                    help="the fault plan (TOML; default configs/chaos/default.toml)")
    ch.add_argument("--out", required=True, help="output folder (the run's files, chaos.json)")
    ch.add_argument("--netns", action="store_true", help=NETNS_HELP)
    ch.set_defaults(func=_cmd_chaos)

    ky = sub.add_parser("keys", help="fleet certificate authority and per-vehicle keys")
    ksub = ky.add_subparsers(dest="keys_cmd", required=True)
    ki = ksub.add_parser("init", help="create the fleet CA")
    ki.add_argument("--dir", required=True, help="folder for the fleet CA (keep it private)")
    ki.add_argument("--fleet", default="swarm fleet", help="the CA's name")
    kis = ksub.add_parser("issue", help="certificate + MAVLink signing key per name")
    kis.add_argument("names", nargs="+", help="vehicle ids (the certificate common names)")
    kis.add_argument("--dir", required=True, help="the fleet CA's folder (swarm keys init)")
    kis.add_argument("--address", action="append", help="IP address for the certificate")
    kis.add_argument("--days", type=num.positive, help="validity (default: 30 days)")
    kis.add_argument("--agent", type=int, help="the vehicle's agent number (signed answers "
                                               "are checked against it; one name)")
    kr = ksub.add_parser("renew", help="new certificate and TLS key for bundles (same names "
                                       "and addresses; MAVLink keys unchanged)")
    kr.add_argument("bundles", nargs="+", help="bundle folders (swarm deploy render)")
    kr.add_argument("--keys", required=True, help="the fleet key folder the bundles came from")
    kr.add_argument("--days", type=num.positive, help="validity (default: 30 days)")
    kp = ksub.add_parser("provision", help="put a bundle's MAVLink signing key into its "
                                           "ArduPilot autopilot (SETUP_SIGNING, trusted link)")
    kp.add_argument("bundle", help="the vehicle's bundle folder")
    kp.add_argument("--vehicle", help="autopilot URL for this once (default: the bundle's, "
                                      "e.g. the USB port /dev/ttyACM0)")
    ky.set_defaults(func=_cmd_keys)

    dp = sub.add_parser("deploy", help="per-vehicle bundles from a fleet file")
    dsub = dp.add_subparsers(dest="deploy_cmd", required=True)
    dr = dsub.add_parser("render", help="write one bundle per vehicle")
    dr.add_argument("fleet", help="fleet file (TOML, e.g. configs/fleet-local.toml)")
    dr.add_argument("--out", required=True, help="folder for one bundle per vehicle")
    dr.add_argument("--keys", help="fleet key folder (default: OUT/fleet-keys, created)")
    dr.add_argument("--install-prefix", default="/etc/swarm",
                    help="where bundles will live on the vehicles (paths inside the configs)")
    dp.set_defaults(func=_cmd_deploy)

    pf = sub.add_parser("preflight", help="go/no-go on a companion computer, from its bundle")
    pf.add_argument("bundle", nargs="?", help="the vehicle's bundle folder (swarm deploy render)")
    pf.add_argument("--fleet", help="fleet file: ask every running agent over the mesh")
    pf.add_argument("--zenoh", help="with --fleet: the operator's Zenoh config")
    pf.add_argument("--wait", type=num.positive, default=3.0, help="seconds to listen on the mesh")
    pf.add_argument("--max-offset", type=num.positive, default=0.05, help="clock offset bound, s")
    pf.add_argument("--max-jitter", type=num.positive, default=0.02, help="clock jitter bound, s")
    pf.add_argument("--install-fence", action="store_true",
                    help="put the scenario's geofence on the autopilot first (what the agent "
                         "does when it starts), then check it")
    pf.add_argument("--apply-params", action="store_true",
                    help="write the bundle's autopilot parameter file (autopilot.params or "
                         ".param: the scenario's limits and the failsafes) to the autopilot "
                         "first, each read back, then check them")
    pf.set_defaults(func=_cmd_preflight)

    rp = sub.add_parser("replay", help="feed an agent's recorded inputs through the onboard core "
                                       "again; exit 0 when every setpoint matches")
    rp.add_argument("run", help="a swarm sitl output folder, or one agent's .inputs recording")
    rp.add_argument("--agent", type=num.integer(1), required=True, help="agent number 1..N")
    rp.add_argument("--config", help="what-if: another scenario (tuning) for the same inputs")
    rp.add_argument("--out", help="with --config: folder for whatif.csv and whatif.png")
    rp.set_defaults(func=_cmd_replay)

    ro = sub.add_parser("router", help="a Zenoh router in this process (no zenohd needed)")
    _add_zenoh(ro)
    ro.set_defaults(func=_cmd_router)

    mo = sub.add_parser("monitor", help="live terminal view of a running swarm (keys send "
                                        "commands), Foxglove live view, MCAP recording")
    mo.add_argument("--swarm", help="swarm name (default: the --config's, else paper-field)")
    mo.add_argument("--config", help="the scenario (needed for --foxglove and --mcap: site "
                                     "datum, edges and limits)")
    mo.add_argument("--once", type=num.positive, default=None,
                    help="collect this many seconds, print one snapshot and exit (1 if no "
                         "agent was heard)")
    mo.add_argument("--foxglove", type=num.integer(0, 65535), nargs="?", const=8765,
                    default=None, metavar="PORT",
                    help="serve a live Foxglove WebSocket on PORT (default 8765; 0 = any free)")
    mo.add_argument("--foxglove-host", default="127.0.0.1",
                    help="address the Foxglove WebSocket binds (default 127.0.0.1; 0.0.0.0 "
                         "only on a trusted operator network)")
    mo.add_argument("--mcap", help="also record the Foxglove channels to this MCAP file")
    mo.add_argument("--write-layout", metavar="FILE",
                    help="write the Foxglove layout for --config's swarm to FILE and exit "
                         "(configs/foxglove-layout.json is paper-field's)")
    _add_zenoh(mo)
    mo.set_defaults(func=_cmd_monitor)

    s = sub.add_parser("sim", help="simulate a scenario (exact law or deployed controller)")
    s.add_argument("config", help="the scenario file (TOML, e.g. configs/paper-field.toml)")
    s.add_argument("--mode", choices=("exact", "deployed"), default="exact",
                   help="exact: the paper's law; deployed: every agent's onboard core")
    s.add_argument("--integrator", choices=("auto", "dop853", "lsoda"), default=None,
                   help="exact mode: dop853 (compiled with numba), lsoda (scipy, on the numpy "
                        "law), auto: dop853 where numba is installed (default: sim.integrator)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--duration", type=num.positive, default=None,
                   help="seconds (default: sim.duration)")
    s.add_argument("--plots", action="store_true", help="also write the paper's figures as PNG")
    s.add_argument("--seed", type=int, default=0, help="seed of the sensing noise (deployed)")
    s.set_defaults(func=_cmd_sim)
    return ap


def main(argv: list[str] | None = None) -> int:
    from swarm.field import lifeline

    lifeline.bind_to_parent()  # started by swarm sitl: end with it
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
    except OSError as exc:  # a folder or file this machine will not let us write or read
        where = f" {exc.filename}" if exc.filename else ""
        print(f"swarm: cannot use{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("swarm: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
