"""The ``drake-etnmpc`` command line.

Every user error (a bad flag, a bad scenario file, an unavailable solver, an
``--out`` that is a file) ends with one line on stderr and exit status 2, never
a traceback. A run stopped with Ctrl-C still writes what it computed (exit 130).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .scenario import ScenarioError

__all__ = ["main"]

CONTROLLERS = ("etnmpc", "periodic-nmpc", "geometric")
SOLVERS = ("snopt", "ipopt", "osqp")
TRIGGERS = ("loose", "medium", "tight")


class UsageError(Exception):
    """A command-line mistake: reported in one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse would print the usage first)
        raise UsageError(f"{self.prog}: {message}")


def _positive_float(name):
    def parse(text):
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} {text!r}: not a number") from None
        if not (v > 0 and v < float("inf")):
            raise argparse.ArgumentTypeError(f"{name} {text!r}: must be a positive number")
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
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def common(sp, out_default="out"):
        sp.add_argument("--scenario", default="paper-circle", help="built-in name or a .toml file")
        sp.add_argument("--solver", choices=SOLVERS, help="NMPC solver (default: the scenario's)")
        sp.add_argument("--out", default=out_default, help="output directory")
        sp.add_argument("--quiet", action="store_true", help="no progress on stderr")

    s = sub.add_parser("simulate", help="simulate one controller on a scenario")
    common(s)
    s.add_argument("--controller", choices=CONTROLLERS, default="etnmpc")
    s.add_argument("--trigger", choices=TRIGGERS, help="trigger condition preset (etnmpc)")
    s.add_argument("--duration", type=_positive_float("--duration"), help="simulated seconds")

    c = sub.add_parser("compare", help="periodic NMPC, the three trigger conditions and the geometric baseline")
    common(c, "out/compare")
    c.add_argument("--duration", type=_positive_float("--duration"), help="simulated seconds")

    d = sub.add_parser("diagram", help="Graphviz of the whole diagram")
    d.add_argument("--scenario", default="paper-circle")
    d.add_argument("--controller", choices=CONTROLLERS, default="etnmpc")
    d.add_argument("--out", default="diagrams")

    b = sub.add_parser("bench", help="NMPC solve-time benchmark (JSON on stdout)")
    b.add_argument("--scenario", default="paper-circle")
    b.add_argument("--solver", choices=SOLVERS, action="append", help="repeatable; default all three")
    b.add_argument("--horizon", type=_positive_int("--horizon"), action="append", help="repeatable")
    b.add_argument("--quads", type=_positive_int("--quads"), action="append", help="repeatable")
    b.add_argument("--repeats", type=_positive_int("--repeats"), default=40)
    b.add_argument("--plant", action="store_true", help="benchmark the plant's simulation speed instead")
    b.add_argument("--quiet", action="store_true")

    sub.add_parser("scenarios", help="list the built-in scenarios")
    return p


def _check_out_dir(path: str) -> Path:
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise UsageError(f"--out {path}: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UsageError(f"--out {path}: cannot create directory: {e.strerror}") from None
    return out


def _check_solver(solver: str | None, scenario) -> None:
    from pydrake.solvers import IpoptSolver, OsqpSolver, SnoptSolver

    name = solver or scenario.nmpc.solver
    cls = {"snopt": SnoptSolver, "ipopt": IpoptSolver, "osqp": OsqpSolver}[name]
    if not cls().available():
        raise UsageError(f"--solver {name}: not available in this Drake build")


def _print_summary(summary: dict, out: Path) -> None:
    keys = ("payload_position_rmse_m", "payload_position_max_error_m", "nmpc_solves", "nmpc_failures",
            "realtime_factor", "min_cable_tension_n", "max_cable_length_error_m")
    parts = []
    for k in keys:
        v = summary.get(k)
        parts.append(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}")
    print(f"{summary['scenario']} {summary['controller']}: " + " ".join(parts))
    print(f"wrote {out}/summary.json, trajectory.npz and figures")


def cmd_simulate(args) -> int:
    from .simulation import prepare_scenario, simulate

    out = _check_out_dir(args.out)
    scenario = prepare_scenario(args.scenario, solver=args.solver, trigger=args.trigger)
    if args.controller != "geometric":
        _check_solver(args.solver, scenario)
    result = simulate(scenario, args.controller, args.duration, progress=not args.quiet)
    result.save(out)
    _print_summary(result.summary, out)
    if result.summary.get("stopped_because") == "interrupted":
        print("interrupted: wrote what was computed", file=sys.stderr)
        return 130
    return 0


def cmd_compare(args) -> int:
    from .compare import run_compare

    out = _check_out_dir(args.out)
    from .simulation import prepare_scenario

    scenario = prepare_scenario(args.scenario, solver=args.solver)
    _check_solver(args.solver, scenario)
    table = run_compare(scenario, out, duration=args.duration, progress=not args.quiet)
    print(table)
    return 0


def cmd_diagram(args) -> int:
    from .diagram_export import export_diagram
    from .simulation import prepare_scenario

    out = _check_out_dir(args.out)
    paths = export_diagram(prepare_scenario(args.scenario), args.controller, out)
    for p in paths:
        print(f"wrote {p}")
    return 0


def cmd_bench(args) -> int:
    from .simulation import prepare_scenario

    scenario = prepare_scenario(args.scenario)
    if args.plant:
        from .plant_bench import plant_benchmark

        res = plant_benchmark(n_quads_list=tuple(args.quads or (4, 16)))
    else:
        from .bench import nmpc_benchmark

        for s in args.solver or ():
            _check_solver(s, scenario)
        runs = [
            nmpc_benchmark(scenario, list(args.solver or SOLVERS), h, n, args.repeats)
            for h in (args.horizon or (scenario.nmpc.horizon,))
            for n in (args.quads or (scenario.n_quads,))
        ]
        res = runs[0] if len(runs) == 1 else runs
    print(json.dumps(res, indent=2))
    return 0


def cmd_scenarios(args) -> int:
    from .scenario import builtin_scenarios

    for name, desc in builtin_scenarios().items():
        print(f"{name:18s} {desc}")
    return 0


COMMANDS = {"simulate": cmd_simulate, "compare": cmd_compare, "diagram": cmd_diagram, "bench": cmd_bench,
            "scenarios": cmd_scenarios}


def main(argv=None) -> int:
    """Entry point of ``drake-etnmpc``; returns the exit status."""
    parser = _make_parser()
    try:
        args = parser.parse_args(argv)
        return COMMANDS[args.command](args)
    except UsageError as e:
        print(str(e), file=sys.stderr)
        return 2
    except ScenarioError as e:
        print(f"drake-etnmpc: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("drake-etnmpc: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
