"""The ``drake-etnmpc`` command line.

Every user error (a bad flag, a bad scenario file, an unavailable solver, an
``--out`` that is a file, a bad ``--param``) ends with one line on stderr and
exit status 2, never a traceback. A run stopped with Ctrl-C still writes what it
computed (exit 130). Anything unexpected is one line ``drake-etnmpc <command>: internal
error: ...`` and exit status 1; ``simulate`` still writes the partial results
first (``summary.json`` with ``completed = false``), and so does a simulation
that Drake stops (an integrator failure), also with exit status 1.

Every message on stderr (errors, notices) has one form, ``drake-etnmpc <command>: ...``
(:func:`drake_etnmpc.core.text.message`); ``--quiet`` silences the notices and progress bars.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from drake_etnmpc.config.params import CONTROLLERS, NMPC_CONTROLLERS, SOLVERS, TRIGGER_PRESETS, ScenarioError
from drake_etnmpc.core.text import first_line, message, notifier

__all__ = ["main"]


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2. ``command``: the sub-command
    it concerns, when the parser knows it before the arguments are parsed."""

    def __init__(self, text: str, command: str | None = None):
        super().__init__(text)
        self.command = command


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse would print the usage first)
        raise UsageError(message, command=self.prog.partition(" ")[2] or None)


def _positive_float(name, *, or_zero: bool = False):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a number") from None
        if not ((v > 0 or (or_zero and v == 0)) and v < float("inf")):
            what = "0 or a positive number" if or_zero else "a positive number"
            raise argparse.ArgumentTypeError(f"{name} {text!r}: must be {what}")
        return v

    return parse


def _nonnegative_int(name):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a whole number") from None
        if v < 0:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: must be 0 or more")
        return v

    return parse


def _positive_int(name):
    def parse(text):
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a whole number") from None
        if v <= 0:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: must be positive")
        return v

    return parse


def _make_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="drake-etnmpc", description="Event-triggered NMPC for cable-suspended payload transport.")
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, out_default="out"):
        sp.add_argument("--scenario", default="paper-circle", help="built-in name or a .toml file")
        sp.add_argument("--solver", choices=SOLVERS, help="NMPC solver (default: the scenario's)")
        sp.add_argument("--out", default=out_default, help=f"output directory (default {out_default})")
        sp.add_argument("--quiet", action="store_true", help="no progress on stderr")

    s = sub.add_parser("simulate", help="simulate one controller on a scenario")
    common(s)
    s.add_argument("--controller", choices=CONTROLLERS, default="etnmpc", help="default etnmpc")
    s.add_argument("--trigger", choices=tuple(TRIGGER_PRESETS),
                   help="trigger condition preset of --controller etnmpc (default: the scenario's, medium)")
    s.add_argument("--ancillary", action="store_const", const=True, default=None,
                   help="ancillary feedback between solves ([trigger] ancillary; see drake_etnmpc/nmpc/ancillary.py)")
    s.add_argument("--duration", type=_positive_float("--duration"),
                   help="simulated seconds (default: the scenario's [simulation] duration, 15)")
    s.add_argument("--no-replay", dest="replay", action="store_false",
                   help="do not write the 3-D Meshcat replay (replay.html)")
    s.add_argument("--meshcat", action="store_true",
                   help="show the run live in Meshcat while it simulates (a server on localhost; its URL is "
                        "printed on stderr); afterwards the replay stays there, until Enter when run from a terminal")
    s.add_argument("--realtime", type=_positive_float("--realtime", or_zero=True), metavar="RATE",
                   help="with --meshcat: pace the run at RATE x real time (default 1; 0 runs as fast as it can)")

    c = sub.add_parser("compare", help="periodic NMPC, the three trigger conditions and the geometric baseline")
    common(c, "out/compare")
    c.add_argument("--duration", type=_positive_float("--duration"),
                   help="simulated seconds per run (default: the scenario's [simulation] duration, 15)")
    c.add_argument("--ancillary", action="store_const", const=True, default=None,
                   help="ancillary feedback between solves ([trigger] ancillary) for every NMPC run; the "
                        "periodic NMPC uses it only after a failed solve")

    d = sub.add_parser("diagram", help="Graphviz of the whole diagram")
    d.add_argument("--scenario", default="paper-circle", help="built-in name or a .toml file")
    d.add_argument("--controller", choices=CONTROLLERS, default="etnmpc", help="default etnmpc")
    d.add_argument("--out", default="diagrams", help="output directory (default diagrams)")

    b = sub.add_parser("bench", help="NMPC solve-time benchmark (JSON on stdout)")
    b.add_argument("--scenario", default="paper-circle", help="built-in name or a .toml file (not with --plant)")
    b.add_argument("--solver", choices=SOLVERS, action="append", help="repeatable; default all three")
    b.add_argument("--horizon", type=_positive_int("--horizon"), action="append", help="repeatable")
    b.add_argument("--quads", type=_positive_int("--quads"), action="append", help="repeatable")
    b.add_argument("--repeats", type=_positive_int("--repeats"),
                   help="timed solves per case (default 40); with --loop runs per configuration, with --plant "
                        "runs per team (default 3)")
    b.add_argument("--plant", action="store_true", help="benchmark the plant's simulation speed instead")
    b.add_argument("--loop", action="store_true",
                   help="the closed loop's real-time factor instead: periodic NMPC and every trigger preset per "
                        "solver, against the geometric controller (one core, medians)")
    b.add_argument("--duration", type=_positive_float("--duration"),
                   help="simulated seconds per --loop run (default 15) or --plant run (default 5)")
    b.add_argument("--quiet", action="store_true", help="no progress on stderr (--loop, --figures)")
    b.add_argument("--figures", action="store_true",
                   help="the speed figures of docs/speed.md: each solver and the closed loop against its anchor "
                        "(CasADi, the baseline revision) measured in the same call")
    b.add_argument("--anchors", metavar="DIR",
                   help="folder of casadi_payload_ocp.py (--figures; default shared/anchors above the working directory)")
    b.add_argument("--baseline-rev", metavar="REV", default="5299ad4",
                   help="git revision the closed loop is compared with (--figures; default 5299ad4)")

    w = sub.add_parser("sweep", help="a grid of seeded runs on dask.distributed (see drake_etnmpc/analysis/sweep.py)")
    w.add_argument("--suite", help="a built-in sweep: " + ", ".join(_suite_names()))
    w.add_argument("--scenario", help="base scenario, built-in name or .toml (default paper-circle)")
    w.add_argument("--param", action="append", default=[], metavar="PATH=VALUES",
                   help="repeatable: section.key, seed, controller, n_quads, mass_jitter, attachment_jitter, "
                        "gust_jitter, force_jitter = a,b,c or start:stop[:step]")
    w.add_argument("--controller", choices=CONTROLLERS, help="default geometric (or the suite's)")
    w.add_argument("--solver", choices=SOLVERS, help="NMPC solver of every run")
    w.add_argument("--duration", type=_positive_float("--duration"), help="simulated seconds per run")
    w.add_argument("--scheduler", help="address of a running dask scheduler (default: a LocalCluster)")
    w.add_argument("--workers", type=_nonnegative_int("--workers"), default=2,
                   help="LocalCluster worker processes, 1 thread each (0: run here, without Dask)")
    w.add_argument("--out", default="out/sweep", help="output directory")
    w.add_argument("--quiet", action="store_true", help="no progress on stderr")

    sub.add_parser("scenarios", help="list the built-in scenarios")
    return p


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("drake_etnmpc")
    except PackageNotFoundError:  # run from a source tree that is not installed
        return "(not installed)"


def _suite_names():
    from drake_etnmpc.analysis.sweep import SUITES

    return tuple(SUITES)


def _check_out_dir(path: str) -> Path:
    """The ``--out`` directory, created, and checked writable before any run (so no result is
    computed only to be lost)."""
    import tempfile

    if not str(path).strip():
        raise UsageError("--out: empty; give a directory (default out)")
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot create directory: {e.strerror}") from None
    try:
        with tempfile.TemporaryFile(dir=out):
            pass
    except OSError as e:
        raise UsageError(f"--out {path}: cannot write there: {e.strerror}") from None
    return out


def _check_controller_flags(args) -> None:
    """``--trigger`` and ``--ancillary`` act on the event-triggered NMPC only: refuse them
    with another controller rather than ignore them."""
    if args.trigger is not None and args.controller != "etnmpc":
        raise UsageError(f"--trigger {args.trigger}: a trigger preset of the event-triggered NMPC; "
                         f"--controller {args.controller} has no trigger (use --controller etnmpc)")
    if args.ancillary and args.controller == "geometric":
        raise UsageError("--ancillary: the feedback between NMPC solves; --controller geometric has no NMPC")


def _check_solver(solver: str | None, scenario) -> None:
    from pydrake.solvers import IpoptSolver, OsqpSolver, SnoptSolver

    name = solver or scenario.nmpc.solver
    cls = {"snopt": SnoptSolver, "ipopt": IpoptSolver, "osqp": OsqpSolver}[name]
    if not cls().available():
        raise UsageError(f"--solver {name}: not available in this Drake build")


def _print_summary(summary: dict, out: Path, *, replay: bool = True) -> None:
    keys = ("payload_position_rmse_m", "payload_position_max_error_m", "nmpc_solves", "nmpc_failures",
            "realtime_factor", "min_cable_tension_n", "max_cable_length_error_m", "slack_events",
            "thrust_saturation_fraction")
    faults = summary.get("faults", {}).get("active", [])
    if "comm" in faults:
        keys += ("messages_sent", "messages_lost")
    if summary.get("min_obstacle_clearance_m") is not None:
        keys += ("min_obstacle_clearance_m", "obstacle_collision")
    parts = []
    for k in keys:
        v = summary.get(k)
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    print(f"{summary['scenario']} {summary['controller']}: " + " ".join(parts))
    if faults:
        f = summary["faults"]
        v = f.get("payload_position_max_error_after_onset_m")
        print(f"faults: {', '.join(faults)} from t = {f.get('onset_s')} s; max position error after onset "
              + (f"{v:.4g} m" if isinstance(v, float) else str(v)))
    print(f"wrote {out}/summary.json, trajectory.npz, figures" + (" and replay.html" if replay else ""))


def _warn(command: str, text: str) -> None:
    """One line on stderr, whatever ``--quiet`` says (a result the caller must hear of)."""
    notifier(command)(text)


def _notices(args, command: str):
    """``say(text)`` for the command's notices: a prefixed line on stderr, nothing with ``--quiet``."""
    return (lambda text: None) if getattr(args, "quiet", False) else notifier(command)


def cmd_simulate(args) -> int:
    from drake_etnmpc.simulation import prepare_scenario, simulate

    _check_controller_flags(args)
    if args.realtime is not None and not args.meshcat:
        raise UsageError("--realtime: paces the --meshcat live view; add --meshcat (or leave --realtime out)")
    scenario = prepare_scenario(args.scenario, solver=args.solver, trigger=args.trigger, ancillary=args.ancillary)
    if args.controller != "geometric":
        _check_solver(args.solver, scenario)
    out = _check_out_dir(args.out)
    say = _notices(args, "simulate")
    meshcat, rate = None, 0.0
    if args.meshcat:
        from drake_etnmpc.analysis.team_scene import new_meshcat

        meshcat = new_meshcat()
        rate = 1.0 if args.realtime is None else args.realtime
        pace = f"paced at {rate:g}x real time" if rate > 0 else "free-running"
        _warn("simulate", f"Meshcat live view at {meshcat.web_url()} ({pace})")
    result = simulate(scenario, args.controller, args.duration, progress=not args.quiet, meshcat=meshcat,
                      realtime_rate=rate)
    try:
        say("writing figures" + (" and replay.html" if args.replay else "") + " ...")
        result.save(out)
        if args.replay:
            from drake_etnmpc.analysis.replay import save_replay_html

            save_replay_html(result, out / "replay.html", meshcat=meshcat)
    except KeyboardInterrupt:  # a second Ctrl-C while saving: keep at least the summary
        result.save(out, figures=False)
        raise
    _print_summary(result.summary, out, replay=args.replay)
    why = result.summary.get("stopped_because")
    if why == "interrupted":
        _warn("simulate", "interrupted: wrote what was computed")
        return 130
    if why:
        t = result.summary.get("duration_s")
        _warn("simulate", f"{why} (stopped at t = {t:.3f} s; partial results in {out})")
        return 1
    solves, failures = result.summary.get("nmpc_solves", 0), result.summary.get("nmpc_failures", 0)
    if solves and failures == solves:
        _warn("simulate", f"every NMPC solve failed ({failures} of {solves}): the team flew the first plan's "
                          f"fallback; see the solve statuses in {out}/summary.json")
        return 1
    if meshcat is not None and sys.stdin.isatty():
        _hold_meshcat(meshcat, replay=args.replay)
    return 0


def _hold_meshcat(meshcat, *, replay: bool) -> None:
    """Keep the Meshcat server (and what it shows) alive until Enter or Ctrl-C."""
    what = "the replay" if replay else "the last frame"
    _warn("simulate", f"Meshcat shows {what} at {meshcat.web_url()}; press Enter to exit")
    try:
        input()
    except (EOFError, KeyboardInterrupt):
        pass


def cmd_compare(args) -> int:
    from drake_etnmpc.analysis.compare import CompareInterrupted, run_compare_summaries

    from drake_etnmpc.simulation import prepare_scenario

    scenario = prepare_scenario(args.scenario, solver=args.solver, ancillary=args.ancillary)
    _check_solver(args.solver, scenario)
    out = _check_out_dir(args.out)
    try:
        rows, table = run_compare_summaries(scenario, out, duration=args.duration, progress=not args.quiet,
                                            say=_notices(args, "compare"))
    except CompareInterrupted:
        _warn("compare", f"interrupted: wrote the runs so far to {out}")
        return 130
    print(table)
    stopped = [f"{r['run']} ({r['stopped_because']})" for r in rows if r.get("stopped_because")]
    if stopped:
        _warn("compare", f"runs that did not finish: {', '.join(stopped)}; partial results in {out}")
        return 1
    return 0


def cmd_diagram(args) -> int:
    from drake_etnmpc.analysis.diagram_export import export_diagram
    from drake_etnmpc.simulation import prepare_scenario

    scenario = prepare_scenario(args.scenario)
    out = _check_out_dir(args.out)
    paths = export_diagram(scenario, args.controller, out)
    for p in paths:
        print(f"wrote {p}")
    if not any(p.suffix == ".svg" for p in paths):
        dot = paths[0]
        _warn("diagram", f"Graphviz's dot is not installed, so no SVG was written; get it with "
                         f"'apt-get install graphviz' (then run this again), or run "
                         f"'dot -Tsvg {dot} -o {dot.with_suffix('.svg')}' where Graphviz is installed")
    return 0


#: The flags each bench mode does not use (refused rather than ignored).
_BENCH_UNUSED = {"--plant": ("--scenario", "--solver", "--horizon"), "--loop": ("--horizon", "--quads"),
                 "solves": ("--duration",),
                 "--figures": ("--scenario", "--solver", "--horizon", "--quads", "--duration")}


def cmd_bench(args) -> int:
    from drake_etnmpc.simulation import prepare_scenario

    if sum((args.plant, args.loop, args.figures)) > 1:
        raise UsageError("--plant, --loop and --figures: choose one benchmark")
    mode = "--plant" if args.plant else "--loop" if args.loop else "--figures" if args.figures else "solves"
    if mode != "--figures" and (args.anchors is not None or args.baseline_rev != "5299ad4"):
        raise UsageError("--anchors and --baseline-rev: only with --figures; see drake-etnmpc bench --help")
    given = {"--scenario": args.scenario != "paper-circle", "--solver": bool(args.solver),
             "--horizon": bool(args.horizon), "--quads": bool(args.quads), "--duration": args.duration is not None}
    for flag in _BENCH_UNUSED[mode]:
        if given[flag]:
            what = f"bench {mode}" if mode != "solves" else "the NMPC solve benchmark (bench without --loop or --plant)"
            raise UsageError(f"{flag}: not used by {what}; see drake-etnmpc bench --help")
    for q in args.quads or ():
        if not 3 <= q <= 16:
            raise UsageError(f"--quads {q}: the team needs 3 to 16 quadrotors")
    scenario = prepare_scenario(args.scenario)
    for s in args.solver or ():
        _check_solver(s, scenario)
    if args.figures:
        from drake_etnmpc.analysis.speed_figures import speed_figures

        if args.anchors is not None and not Path(args.anchors).is_dir():
            raise UsageError(f"--anchors {args.anchors}: not a folder")
        say = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
        res = speed_figures(anchors=args.anchors, repeats=args.repeats or 40, baseline_rev=args.baseline_rev,
                            progress=say)
        print(json.dumps(res, indent=2))
        return 0
    if args.loop:
        from drake_etnmpc.analysis.loop_bench import realtime_benchmark

        say = None if args.quiet else notifier("bench")
        res = realtime_benchmark(args.scenario, tuple(args.solver or SOLVERS), args.duration or 15.0,
                                 repeats=args.repeats or 3, progress=say)
        print(json.dumps(res, indent=2))
        if not res["completed"]:
            _warn("bench", "interrupted: reported the runs that finished")
            return 130
        return 0
    elif args.plant:
        from drake_etnmpc.analysis.plant_bench import plant_benchmark

        res = plant_benchmark(n_quads_list=tuple(args.quads or (4, 16)), duration=args.duration or 5.0,
                              repeats=args.repeats or 3)
    else:
        from drake_etnmpc.analysis.bench import nmpc_benchmark

        runs = [
            nmpc_benchmark(scenario, list(args.solver or SOLVERS), h, n, args.repeats or 40)
            for h in (args.horizon or (scenario.nmpc.horizon,))
            for n in (args.quads or (scenario.n_quads,))
        ]
        res = runs[0] if len(runs) == 1 else runs
    print(json.dumps(res, indent=2))
    return 0


def cmd_sweep(args) -> int:
    from drake_etnmpc.analysis.sweep import SUITES, SchedulerError, make_run_specs, parse_param, run_sweep, write_sweep

    suite = {}
    if args.suite is not None:
        if args.suite not in SUITES:
            raise UsageError(f"--suite {args.suite}: no such suite (built-in: {', '.join(SUITES)})")
        suite = SUITES[args.suite]
    params = list(suite.get("params", []))
    given = set()
    for text in args.param:  # a --param replaces the suite's value of its path (in place)
        path, values = parse_param(text)
        if path in given:
            raise UsageError(f"--param {path}: given twice")
        given.add(path)
        paths = [p for p, _ in params]
        if path in paths:
            params[paths.index(path)] = (path, values)
        else:
            params.append((path, values))
    scenario = args.scenario or suite.get("scenario", "paper-circle")
    controller = args.controller or suite.get("controller", "geometric")
    duration = args.duration or suite.get("duration")
    if args.workers == 0 and args.scheduler:
        raise UsageError("--workers 0 runs without Dask; it cannot be combined with --scheduler")
    if args.workers != 0 or args.scheduler:
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            raise UsageError("sweep: parallel runs need dask.distributed, which is not installed: "
                             "pip install -e \".[sweep]\" (or --workers 0 to run one after another here)")
    specs = make_run_specs(scenario, params, controller=controller, duration=duration, solver=args.solver)
    controllers = {s["params"].get("controller", s["controller"]) for s in specs}
    if controllers & set(NMPC_CONTROLLERS):
        from drake_etnmpc.simulation import prepare_scenario

        _check_solver(args.solver, prepare_scenario(scenario))
    out = _check_out_dir(args.out)
    if args.scheduler:
        where = args.scheduler
    else:
        where = f"LocalCluster({args.workers} processes x 1 thread)" if args.workers else "sequential, in process"
    dur = specs[0]["duration"] if specs else duration
    meta = {"title": f"sweep of {scenario} ({args.suite or 'custom'})", "suite": args.suite, "scenario": scenario,
            "controller": controller, "duration_s": dur, "params": {p: v for p, v in params},
            "runs_planned": len(specs), "scheduler": where,
            "command": _sweep_command(scenario, controller, dur, params, args.solver)}
    wall0 = time.perf_counter()
    try:
        rows, finished = run_sweep(specs, scheduler=args.scheduler, workers=args.workers, progress=not args.quiet)
    except SchedulerError as e:
        raise UsageError(str(e)) from None
    meta.update(completed=finished, wall_time_s=time.perf_counter() - wall0)
    report = write_sweep(rows, out, meta=meta)
    print(f"{report['runs']}/{report['runs_planned']} runs, {report['crashes']} crashed, {report['nans']} with NaN; "
          f"position RMSE median {_fmt(report['median_rmse_m'])} m, worst {_fmt(report['worst_rmse_m'])} m; "
          f"max error worst {_fmt(report['worst_max_error_m'])} m")
    by_index = {r["index"]: r for r in rows}
    pcols = [p for p, v in params if len(v) > 1]
    print("worst cases (by position RMSE):")
    for i in report["worst"][:5]:
        r = by_index[i]
        ps = " ".join(f"{p}={r.get('param:' + p)}" for p in pcols)
        extra = f" error={r['error']}" if r["crashed"] else ""
        print(f"  #{i} {ps} rmse={_fmt(r['payload_position_rmse_m'])} max={_fmt(r['payload_position_max_error_m'])}"
              f" mass_factor={_fmt(r['payload_mass_factor'])} gust={_fmt(r['gust_amplitude_n'])}{extra}")
    print(f"wrote {out}/sweep.csv, sweep.json, worst_cases.csv and sweep.png")
    if not finished:
        _warn("sweep", "interrupted: wrote the runs that finished")
        return 130
    return 0


def _sweep_command(scenario, controller, duration, params, solver) -> str:
    """The ``drake-etnmpc sweep`` command line that repeats these runs (stored in sweep.json)."""
    def values(v):
        if len(v) > 2 and all(isinstance(x, int) and not isinstance(x, bool) for x in v) and \
                v == list(range(v[0], v[-1] + 1)):
            return f"{v[0]}:{v[-1] + 1}"
        return ",".join(json.dumps(x) if isinstance(x, list) else str(x) for x in v)

    parts = ["drake-etnmpc sweep", f"--scenario {scenario}", f"--controller {controller}"]
    if solver:
        parts.append(f"--solver {solver}")
    if duration is not None:
        parts.append(f"--duration {duration:g}")
    parts += [f"--param {p}={values(v)}" for p, v in params]
    return " ".join(parts)


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def cmd_scenarios(args) -> int:
    from drake_etnmpc.config.loading import builtin_scenarios

    scenarios = builtin_scenarios()
    width = max(map(len, scenarios), default=0)
    for name, desc in scenarios.items():
        print(f"{name:{width}s}  {desc}")
    return 0


COMMANDS = {"simulate": cmd_simulate, "compare": cmd_compare, "diagram": cmd_diagram, "bench": cmd_bench,
            "sweep": cmd_sweep, "scenarios": cmd_scenarios}


def _command_in(argv) -> str | None:
    """The sub-command named in ``argv`` (for a message about arguments the parser refused)."""
    words = sys.argv[1:] if argv is None else argv
    return next((w for w in words if w in COMMANDS), None)


def main(argv=None) -> int:
    """Entry point of ``drake-etnmpc``; returns the exit status."""
    from drake_etnmpc.core.compiled import compilation_notice

    parser = _make_parser()
    command = None
    try:
        args = parser.parse_args(argv)
        command = args.command
        with compilation_notice(_notices(args, command)):
            return COMMANDS[command](args)
    except UsageError as e:
        print(message(e.command or command or _command_in(argv), str(e)), file=sys.stderr)
        return 2
    except ScenarioError as e:
        print(message(command, str(e)), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(message(command, "interrupted"), file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as e:  # noqa: BLE001 - never a traceback: one line, exit 1
        print(message(command, f"internal error: {type(e).__name__}: {first_line(e, if_empty='')}"), file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
