"""The ``skyrail`` command line: one sub-command per process or tool of the architecture's CLI contract."""

from __future__ import annotations

import argparse
import importlib
import json
import logging
import os
import sys
from pathlib import Path
from types import ModuleType

from protocol.cliargs import finite, port
from protocol.shell import EXIT_BAD_INPUT
from protocol.shot import ShotError, builtin_shot_names, resolve_shot

# Every command's modules are imported when that command is parsed, not before: a process started for one command
# (an agent, the coordinator, the scene) does not load the planner, the report's plots or the director's web server
# that it never uses (``skyrail coordinator`` started in 0.3 s instead of 1.2 s).


class BadInput(Exception):
    """A bad flag or argument: printed as one line, exit code 2."""


def _positive_int_list(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a comma-separated list of integers, got {text!r}") from None
    if not values or any(v < 1 or v > 8 for v in values):
        raise argparse.ArgumentTypeError(f"drone counts must be between 1 and 8, got {text!r}")
    return values


def _bounded_int(lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be between {lo} and {hi}, got {v}")
        return v
    return parse


def _mismatch(args):
    from bebop_bridge import plant as plant_args
    try:
        return plant_args.from_args(args)
    except ValueError as exc:
        raise BadInput(str(exc)) from None


SEQUENTIAL_HELP = ("every drone plans against every other in the shot's order each tick (default: drones that cannot "
                   "meet or see each other within the horizon are in separate groups, which plan at the same time)")


def cmd_sim(args) -> int:
    from studio.report import report
    mismatch = _mismatch(args)
    shot = resolve_shot(args.shot)
    report.run_and_report(shot, Path(args.out), mode="sim", mismatch=mismatch, seed=args.seed, sequential=args.sequential)
    return 0


def _check_minutes(args) -> None:
    """A real-time run's --minutes (soak, chaos)."""
    from studio.run import soak
    if not (0 < args.minutes <= soak.MAX_MINUTES):
        raise BadInput(f"--minutes: from more than 0 to {soak.MAX_MINUTES:g}, got {args.minutes:g}")


def cmd_soak(args) -> int:
    from studio.run import soak
    _check_minutes(args)
    warmup = args.warmup if args.warmup is not None else min(soak.DEFAULT_WARMUP_S, 12.0 * args.minutes)
    if not 0 <= warmup < 60.0 * args.minutes:
        raise BadInput(f"--warmup: from 0 to less than the soak's {60.0 * args.minutes:g} s, got {warmup:g}")
    if not 0.5 <= args.every <= 600:
        raise BadInput(f"--every: from 0.5 to 600 s, got {args.every:g}")
    return soak.main(args.shot, args.minutes, Path(args.out), json_path=Path(args.json) if args.json else None,
                     warmup_s=warmup, period_s=args.every)


def cmd_chaos(args) -> int:
    from studio.run import chaos
    _check_minutes(args)   # --faults is at least 1 by its type
    shot = resolve_shot(args.shot)
    if args.drones is not None and not 1 <= args.drones <= len(shot.drones):
        raise BadInput(f"--drones: from 1 to the shot's {len(shot.drones)}, got {args.drones}")
    names = [d.name for d in shot.drones][:args.drones]
    try:
        chaos.chaos_schedule(args.seed, args.faults, 60.0 * args.minutes, names)   # too many faults: said before the run
    except ValueError as exc:
        raise BadInput(str(exc)) from None
    return chaos.main(args.shot, seed=args.seed, faults=args.faults, minutes=args.minutes, out=Path(args.out),
                      json_path=Path(args.json) if args.json else None, drones=args.drones)


class _Seeds(list):
    """Parsed seeds that remember how they were written (for the report)."""

    text = ""


def _seed_list(text: str) -> list[int]:
    from studio.evaluation import evaluate
    try:
        seeds = _Seeds(evaluate.parse_seeds(text))
        seeds.text = text
        return seeds
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{exc} (e.g. 0-39, 1-79/2 for the odd seeds, or 3,5,8)") from None


def _family_list(text: str) -> list[str]:
    from studio.evaluation import evaluate
    try:
        return evaluate.parse_families(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _override(text: str):
    from studio.evaluation import evaluate
    try:
        return evaluate.parse_override(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _eval_json(path: str) -> tuple[Path, dict]:
    p = Path(path)
    if p.is_dir():
        p = p / "eval.json"
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
        doc["records"]  # noqa: B018 - a benchmark's file has its records
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BadInput(f"{path}: not a skyrail eval output ({exc.__class__.__name__}: {exc})") from None
    return p, doc


def _compare_plants(base_path: str, other_path: str) -> None:
    from studio.evaluation import plantcheck
    _, base = _eval_json(base_path)
    where, other = _eval_json(other_path)
    result = plantcheck.compare(base, other)
    print(plantcheck.format_comparison(result))
    out = where.parent / "compare.json"
    out.write_text(json.dumps(result, indent=1) + "\n", encoding="utf-8")
    print(f"compare.json: {out}")


def cmd_eval(args) -> int:
    from studio.evaluation import evaluate, sweep
    if args.compare:
        _compare_plants(*args.compare)
        return 0
    mismatch = _mismatch(args)
    if args.sweep:
        if args.baseline:
            raise BadInput("--sweep: not with --baseline (the sweep's first condition is its reference)")
        try:
            axes = sweep.parse_sweep(args.sweep)
            sweep.conditions(mismatch, axes)   # a value out of range is said before the run
        except ValueError as exc:
            raise BadInput(str(exc)) from None
        sweep.main(families=args.families, seeds=list(args.seeds), jobs=args.jobs, out=Path(args.out), base=mismatch,
               axes=axes, compiled=not args.uncompiled, overrides=args.set)
        return 0
    if args.baseline:
        _eval_json(args.baseline)   # a wrong baseline is said before the run, not after it
    evaluate.main(families=args.families, seeds=list(args.seeds), jobs=args.jobs, out=Path(args.out),
                  seeds_text=getattr(args.seeds, "text", "") or ",".join(map(str, args.seeds)), plant=args.plant,
                  compiled=not args.uncompiled, overrides=args.set, mismatch=mismatch)
    if args.baseline:
        _compare_plants(args.baseline, args.out)
    return 0


def shot_arg_for_children(arg: str | None) -> str:
    """How child processes name the shot: a shipped shot's name, or an absolute path."""
    if arg is None:
        return "demo"
    if not os.path.exists(arg) and not arg.endswith(".toml") and arg in builtin_shot_names():
        return arg
    return os.path.abspath(arg)


def cmd_demo(args) -> int:
    from studio.run import cluster, launcher
    mismatch = _mismatch(args)
    if args.bebop_emulators and mismatch.latency_ms and mismatch.assume_latency_ms is None:
        print("skyrail demo: --bebop-emulators --latency-ms: a Bebop's reports carry no time stamp, so the agents "
              "cannot measure that latency; state it with --assume-latency-ms as on a real drone", flush=True)
    shot = resolve_shot(args.shot)
    link, realtime = "fake://", args.realtime
    if args.bebop_emulators:
        why = launcher.check_bebop_emulators()
        if why is not None:
            raise BadInput(f"--bebop-emulators: {why}")
        link = "bebop-emulator://"
    query = mismatch.link_query()
    if query:
        link += "?" + query
    if args.bebop_emulators and not realtime:
        print("skyrail demo: --bebop-emulators: the emulated drones fly in wall-clock time, so the coordinator "
              "ticks in real time (--realtime)", flush=True)
        realtime = True
    if args.director and not realtime:
        print("skyrail demo: --director: the shot flies in wall-clock time, so that it can be watched and steered "
              "(--realtime)", flush=True)
        realtime = True
    cfg = launcher.DemoConfig(shot=shot, shot_arg=shot_arg_for_children(args.shot), out=Path(args.out), realtime=realtime,
                              link=link, plant=mismatch.metrics(), secure=args.secure, seed=args.seed,
                              coordinator_args=["--sequential"] if args.sequential else [],
                              agent_args=[] if mismatch.assume_latency_ms is None
                              else ["--assume-latency-ms", f"{mismatch.assume_latency_ms:g}"],
                              director_port=(args.director_port or cluster.free_port()) if args.director else None)
    return launcher.main(cfg)


def cmd_bench(args) -> int:
    from benchmarks import distributed, parallel, solve_time, turn_profile
    from studio.run import launcher
    if args.distributed and args.profile:
        raise BadInput("--profile: in one process only (not with --distributed)")
    if args.units and not args.distributed:
        raise BadInput("--units: only with --distributed")
    if args.distributed and args.units:
        try:
            return parallel.main(launcher.fly_for_bench, drones=args.drones, horizon=args.horizon, json_path=args.json,
                                 ticks=args.ticks, realtime=args.realtime)
        except ValueError as exc:
            raise BadInput(str(exc)) from None
    if args.distributed:
        return distributed.main(launcher.fly_for_bench, drones=args.drones, horizon=args.horizon, json_path=args.json,
                                ticks=args.ticks, realtime=args.realtime)
    if args.realtime:
        raise BadInput("--realtime: only with --distributed")
    if args.profile:
        return turn_profile.main(drones=args.drones, horizon=args.horizon, ticks=args.ticks)
    return solve_time.main(drones=args.drones, horizon=args.horizon, json_path=args.json, ticks=args.ticks)


def _service(mod):
    """A sub-command running one service: shot and flags checked here (exit 2 with one line), then ``main(config)``."""

    def run(args) -> int:
        shot = resolve_shot(args.shot)
        try:
            cfg = mod.config_from_args(args, shot)
        except ValueError as exc:
            raise BadInput(str(exc)) from None
        return mod.main(cfg)

    return run


def cmd_set(args) -> int:
    from studio.ops import setcmd
    return setcmd.run(args)


def cmd_monitor(args) -> int:
    from studio.ops import monitor
    return monitor.run(args)


def _add_demo(d: argparse.ArgumentParser) -> None:
    from bebop_bridge import plant as plant_args

    d.add_argument("shot", nargs="?", default=None, help="shot file or shipped shot name (default: the built-in demo)")
    d.add_argument("--out", default="skyrail-out", help="report folder (default ./skyrail-out)")
    d.add_argument("--realtime", action="store_true", help="tick in wall-clock time instead of lockstep")
    d.add_argument("--sequential", action="store_true", help=SEQUENTIAL_HELP)
    d.add_argument("--seed", type=_bounded_int(0, 2**31 - 1), default=0,
                   help="seed of the noise and the gusts (default 0): the same seed flies what sim --seed flies")
    d.add_argument("--bebop-emulators", action="store_true", help="fly every agent's Bebop link against an emulator")
    d.add_argument("--secure", action="store_true",
                   help="a secured studio: certificates made in OUT/certs, every process on its own identity over mutual TLS, "
                        "the router enforcing the shot's access control")
    plant_args.add_arguments(d)
    d.add_argument("--director", action="store_true",
                   help="open the director's studio on the demo (skyrail director; implies --realtime)")
    d.add_argument("--director-port", type=port, default=8080, metavar="PORT",
                   help="with --director: the studio's port (default 8080; 0: any free port)")
    d.set_defaults(func=cmd_demo)


def _add_sim(s: argparse.ArgumentParser) -> None:
    from bebop_bridge import plant as plant_args

    s.add_argument("shot", help="shot file or shipped shot name")
    s.add_argument("--out", default="skyrail-out", help="report folder (default ./skyrail-out)")
    s.add_argument("--seed", type=_bounded_int(0, 2**31 - 1), default=0, help="seed of the noise and the gusts (default 0)")
    plant_args.add_arguments(s, pre_roll=True)
    s.add_argument("--sequential", action="store_true", help=SEQUENTIAL_HELP)
    s.set_defaults(func=cmd_sim)


def _add_soak(so: argparse.ArgumentParser) -> None:
    so.add_argument("shot", help="shot file or shipped shot name")
    so.add_argument("--minutes", type=finite, required=True, help="how long to fly (the actors walk their paths forth "
                                                                   "and back)")
    so.add_argument("--out", default="skyrail-soak", help="output folder (default ./skyrail-soak): soak.json, soak.png, "
                                                          "shot.mcap, metrics.json, logs")
    so.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE")
    so.add_argument("--warmup", type=finite, default=None, metavar="S",
                    help="growth is judged after this many seconds (default 60, or a fifth of a short soak)")
    so.add_argument("--every", type=finite, default=5.0, metavar="S", help="sample every S seconds (default 5)")
    so.set_defaults(func=cmd_soak)


def _add_chaos(ch: argparse.ArgumentParser) -> None:
    ch.add_argument("shot", help="shot file or shipped shot name")
    ch.add_argument("--seed", type=_bounded_int(0, 2**31 - 1), required=True, help="the schedule's seed")
    ch.add_argument("--faults", type=_bounded_int(1, 10000), required=True, help="how many faults")
    ch.add_argument("--minutes", type=finite, default=5.0, help="how long to fly (default 5; the actors walk their "
                                                                 "paths forth and back)")
    ch.add_argument("--drones", type=_bounded_int(1, 64), default=None, help="fly only the shot's first N drones")
    ch.add_argument("--out", default="skyrail-chaos", help="output folder (default ./skyrail-chaos): chaos.json, "
                                                           "shot*.mcap, logs")
    ch.add_argument("--json", default=None, metavar="FILE", help="also write the figures to FILE")
    ch.set_defaults(func=cmd_chaos)


def _add_bench(b: argparse.ArgumentParser) -> None:
    b.add_argument("--drones", type=_positive_int_list, default=[1, 2, 3, 4], help="drone counts (default 1,2,3,4)")
    b.add_argument("--horizon", type=_bounded_int(2, 200), default=20, help="horizon N (default 20)")
    b.add_argument("--ticks", type=_bounded_int(10, 100000), default=200, help="closed-loop ticks per run (default 200)")
    b.add_argument("--json", default=None, help="also write the results to this JSON file")
    b.add_argument("--distributed", action="store_true",
                   help="real processes over Zenoh: per-round time, token hand-over per hop and solve time")
    b.add_argument("--realtime", action="store_true", help="with --distributed: tick in wall-clock time")
    b.add_argument("--units", action="store_true",
                   help="with --distributed: two film units 60 m apart, each count (even) flown in parallel groups "
                        "and --sequential in the same run")
    b.add_argument("--profile", action="store_true",
                   help="where a turn's time goes (filters, preparation, the others' plans, the solver), in one process")
    b.set_defaults(func=cmd_bench)


def _add_eval(ev: argparse.ArgumentParser) -> None:
    from bebop_bridge import plant as plant_args
    from studio.evaluation import evaluate

    ev.add_argument("--families", type=_family_list, default="all",
                    help="comma-separated families, or all (default): cross, occlusion, swap, crossing, orbit, "
                         "obstacles, walk, mixed")
    ev.add_argument("--seeds", type=_seed_list, default="0-39", help="seeds: 0-39 (default), 1-79/2, 3,5,8, ...")
    ev.add_argument("--jobs", type=_bounded_int(1, 64), default=evaluate.default_jobs(),
                    help=f"parallel processes (default {evaluate.default_jobs()}: this machine's cores)")
    plant_args.add_arguments(ev, pre_roll=True)
    ev.add_argument("--out", default="skyrail-eval", help="output folder (default ./skyrail-eval)")
    ev.add_argument("--set", type=_override, action="append", default=[], metavar="TABLE.KEY=VALUE",
                    help="a shot-file setting for every case (TOML value), e.g. weights.visibility=0; repeatable")
    ev.add_argument("--baseline", default=None, metavar="DIR",
                    help="after the run, hold it against DIR/eval.json (the same cases on the ideal twin): safety, "
                         "framing, contour (compare.json)")
    ev.add_argument("--compare", nargs=2, default=None, metavar=("BASE", "OTHER"),
                    help="fly nothing: hold OTHER/eval.json against BASE/eval.json and print the comparison")
    ev.add_argument("--sweep", nargs="+", default=None, metavar="KEY=V1,V2",
                    help="fly the cases under every combination of the values (keys: latency ms, wind m/s, noise m, "
                         "assume ms or none) and print, per condition, the safe runs, framed cameras and cameras on "
                         "contour (against the first condition); writes sweep.json and sweep.png")
    ev.add_argument("--uncompiled", action="store_true",
                    help="CasADi's own function evaluation instead of compiled C (no gcc, no compile step; slower)")
    ev.set_defaults(func=cmd_eval)


def _add_service(module: str):
    """A service's sub-command (agent, coordinator, scene): the module gives its flags and runs its config."""

    def add(sp: argparse.ArgumentParser) -> None:
        mod = importlib.import_module(module)
        mod.add_arguments(sp)
        sp.set_defaults(func=_service(mod))

    return add


def _add_module(module: str, func=None):
    """A command whose module gives its own flags (``add_arguments``) and runs them (``run``, or `func`)."""

    def add(sp: argparse.ArgumentParser) -> None:
        mod: ModuleType = importlib.import_module(module)
        mod.add_arguments(sp)
        sp.set_defaults(func=func or mod.run)

    return add


COMMANDS: dict[str, tuple[str, object]] = {
    "demo": ("the main job: fly a shot with every drone simulated, write the report", _add_demo),
    "sim": ("plan a shot in one process (the reference run), write the report", _add_sim),
    "soak": ("fly a shot looped in real time for minutes, every process's memory, files and threads sampled (leaks, "
             "lost messages)", _add_soak),
    "chaos": ("fly a shot in real time on emulated drones through a seeded schedule of faults (agents, coordinator, "
              "router, recorder, links, motion capture) and check the invariants on the true states", _add_chaos),
    "bench": ("solve-time benchmark (paper Fig. 7) against a baseline measured in the same run", _add_bench),
    "eval": ("the scenario benchmark: seeded families of shots flown in-process and scored", _add_eval),
    "agent": ("one drone's agent process: its planner and its link, on Zenoh", _add_service("agent.service")),
    "coordinator": ("the token ring and the shot clock (lockstep or --realtime)", _add_service("coordinator.service")),
    "scene": ("the simulated set: actors as motion capture, the shot's events as commands",
              _add_service("studio.run.scene")),
    "set": ("live operator edits: framing, rail, land (exit 2 if refused)", _add_module("studio.ops.setcmd", cmd_set)),
    "monitor": ("a live table of every drone, from Zenoh (--once --json: one snapshot)",
                _add_module("studio.ops.monitor", cmd_monitor)),
    "router": ("a Zenoh router: the meeting point of processes on several machines", _add_module("coordinator.router")),
    "bebop-emulator": ("a simulated Bebop 2 speaking ARSDK3 on UDP/TCP", _add_module("bebop_bridge.emulator")),
    "pilot": ("pre-flight tool for one drone: take off, hover, land, status", _add_module("bebop_bridge.pilot")),
    "certs": ("a CA and a key and certificate per identity of a secured studio (mutual TLS)",
              _add_module("studio.ops.certs")),
    "identify": ("fly excitation manoeuvres on a plant and fit the planner model's [vehicle] parameters",
                 _add_module("studio.evaluation.identify")),
    "record": ("record every skyrail message on Zenoh to an MCAP file", _add_module("studio.recording.record")),
    "replay": ("publish an MCAP recording back on Zenoh with its timing", _add_module("studio.recording.replay")),
    "report": ("the report of a recorded run (an MCAP of skyrail record or a demo), as sim writes it",
               _add_module("studio.report.report")),
    "view": ("a live Foxglove WebSocket view of the scene, fed from Zenoh", _add_module("studio.recording.view")),
    "director": ("the director's web studio: watch and steer a shot, author and fly one", _add_module("studio.director")),
}
"""Every sub-command, in the order ``skyrail --help`` lists them: what it does, and what builds its flags."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; given `command`, only that sub-command's flags are built (and its modules imported),
    the others listed by name and purpose as in the whole one ("": none built, as for ``skyrail --help``)."""
    p = argparse.ArgumentParser(prog="skyrail", description="Real-time multi-drone cinematography (Nägeli et al. 2017).")
    p.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (text, add) in COMMANDS.items():
        sp = sub.add_parser(name, help=text)
        if command is None or command == name:
            add(sp)  # type: ignore[operator]
    return p


def _command_of(argv: list[str]) -> str:
    """The sub-command `argv` names: its first word that is not a flag (the top level's only flag takes no value);
    "" where it names none."""
    word = next((a for a in argv if not a.startswith("-")), "")
    return word if word in COMMANDS else ""


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(argv))
    args = parser.parse_args(argv)
    services = ("agent", "coordinator", "scene")
    level = logging.DEBUG if args.verbose else (logging.INFO if args.command in services else logging.WARNING)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        return int(args.func(args) or 0)
    except ShotError as exc:
        print(f"skyrail {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BadInput as exc:
        print(f"skyrail {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"skyrail {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
