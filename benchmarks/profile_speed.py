"""Where the time goes: cProfile of the NMPC solves and of the closed loop (docs/speed.md).

    PYTHONPATH=$PWD python benchmarks/profile_speed.py solve --solver osqp [--quads 4] [--repeats 40]
    PYTHONPATH=$PWD python benchmarks/profile_speed.py loop --controller etnmpc [--solver osqp] [--duration 15]

``solve``: the warm-started solves of ``drake-etnmpc bench`` (after one cold solve) under
cProfile, the time grouped by what it is spent on: the solver itself, Drake's per-solve
program set-up, constraint and Jacobian evaluation (the model), the program updates, Python
glue. ``loop``: one closed-loop run under cProfile, grouped per system (plant derivatives,
quadrotor controllers, allocator, NMPC, loggers) and Drake's own dispatch (the time of
``AdvanceTo`` not inside any Python callback). Shares are printed in percent of the total,
with the call counts; absolute times are machine-load dependent.
"""
from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import sys
import time

import numpy as np


def _stats_table(prof: cProfile.Profile, groups: dict, total: float) -> dict:
    """Inclusive times of the functions named in ``groups`` ({label: [(file part, function)]})."""
    st = pstats.Stats(prof)
    out = {}
    for label, keys in groups.items():
        t, calls = 0.0, 0
        for (file, _line, func), (cc, nc, tt, ct, _callers) in st.stats.items():
            for fpart, fname in keys:
                if fpart in file and func == fname:
                    t += ct
                    calls += nc
        out[label] = {"s": t, "share": t / total if total else 0.0, "calls": calls}
    return out


def _callbacks_by_module(prof: cProfile.Profile, entry: str) -> dict:
    """Inclusive time of the Python functions that C++ calls back from ``entry`` (a pydrake
    method name, e.g. ``AdvanceTo``), grouped by ``module.py:function``."""
    st = pstats.Stats(prof)
    out: dict = {}
    for (file, _line, func), (cc, nc, tt, ct, callers) in st.stats.items():
        if any(entry in c[2] for c in callers):
            key = f"{file.split('/')[-1]}:{func}" if file != "~" else func
            e = out.setdefault(key, {"s": 0.0, "calls": 0})
            e["s"] += ct
            e["calls"] += nc
    return out


def _self_table(prof: cProfile.Profile, total: float, top: int = 25) -> list:
    st = pstats.Stats(prof)
    rows = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]
    return [{"function": f"{f.split('/')[-1]}:{ln}:{fn}", "self_share": tt / total, "calls": nc}
            for (f, ln, fn), (cc, nc, tt, ct, _c) in rows]


def profile_solves(solver: str, n_quads: int, repeats: int, horizon: int | None) -> dict:
    from drake_etnmpc.analysis.bench import DEFAULT_PERTURBATION, perturb_state, team_variant
    from drake_etnmpc.config.loading import load_scenario
    from drake_etnmpc.nmpc.payload_nmpc import PayloadNmpc

    sc = load_scenario("paper-circle")
    if n_quads != sc.system.n_quads:
        sc, _ = team_variant(sc, n_quads)
    nmpc = PayloadNmpc(sc, solver=solver, horizon=horizon)
    H = nmpc.max_horizon
    nmpc.program(H)
    rng = np.random.default_rng(0)
    plan = nmpc.solve(0.0, perturb_state(nmpc.reference.state(0.0), rng, DEFAULT_PERTURBATION))
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    for k in range(1, repeats + 1):
        plan = nmpc.solve(k * nmpc.dt, perturb_state(plan.states[1], rng, DEFAULT_PERTURBATION))
    prof.disable()
    total = time.perf_counter() - t0
    groups = {
        "solve (total)": [("payload_nmpc.py", "solve")],
        "constraint callbacks (BlockEvaluator)": [("transcription.py", "__call__")],
        "model.stage": [("model.py", "stage")],
        "model.rot_step": [("model.py", "rot_step")],
        "SqpProgram.linearise": [("sqp.py", "linearise")],
        "SqpProgram.set_lagrangian_hessian": [("sqp.py", "set_lagrangian_hessian")],
        "ProgramBase.update_costs": [("transcription.py", "update_costs")],
        "ProgramBase.violation": [("transcription.py", "violation")],
        "ProgramBase.cost": [("transcription.py", "cost")],
        "warm_start": [("payload_nmpc.py", "warm_start")],
        "references": [("payload_nmpc.py", "references")],
    }
    inside = _callbacks_by_module(prof, "Solve")
    return {"what": "solves", "solver": solver, "n_quads": n_quads, "horizon": H, "repeats": repeats,
            "wall_s": total, "per_solve_ms": 1e3 * total / repeats,
            "groups": _stats_table(prof, groups, total),
            "callbacks_inside_solve": {k: {**v, "share": v["s"] / total} for k, v in inside.items()},
            "self_top": _self_table(prof, total)}


def profile_loop(controller: str, solver: str | None, trigger: str | None, duration: float,
                 scenario: str) -> dict:
    from drake_etnmpc.diagram import build_diagram
    from drake_etnmpc.simulation import make_simulator, prepare_scenario

    sc = prepare_scenario(scenario, solver=solver, trigger=trigger)
    diagram = build_diagram(sc, controller)
    simulator = make_simulator(diagram, sc)
    simulator.Initialize()
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    simulator.AdvanceTo(duration)
    prof.disable()
    total = time.perf_counter() - t0
    callbacks = _callbacks_by_module(prof, "AdvanceTo")
    # Python frames entered directly from C++ (Drake's callbacks and what they pull through Eval).
    entered = sum(v[0] for (file, _l, _f), (_cc, _nc, _tt, _ct, callers) in pstats.Stats(prof).stats.items()
                  if file != "~" for c, v in callers.items() if c[0] == "~")
    inside = sum(v["s"] for v in callbacks.values())
    callbacks["Drake (AdvanceTo outside the Python callbacks)"] = {"s": total - inside, "calls": 1}
    for v in callbacks.values():
        v["share"] = v["s"] / total
    return {"what": "loop", "scenario": scenario, "controller": controller, "solver": solver, "trigger": trigger,
            "duration_s": duration, "wall_s": total, "realtime_factor": duration / total,
            "python_callbacks_per_controller_step": entered / (duration * float(sc.controller.rate_hz)),
            "callbacks": dict(sorted(callbacks.items(), key=lambda kv: -kv[1]["s"])),
            "self_top": _self_table(prof, total, 40)}


def run_plain(args) -> dict:
    """The same workload without cProfile (for an external sampler: py-spy)."""
    t0 = time.perf_counter()
    if args.what == "solve":
        from drake_etnmpc.analysis.bench import nmpc_benchmark

        nmpc_benchmark("paper-circle", args.solver, args.horizon, args.quads, args.repeats, single_core=False)
    else:
        from drake_etnmpc.diagram import build_diagram
        from drake_etnmpc.simulation import make_simulator, prepare_scenario

        sc = prepare_scenario(args.scenario, solver=args.solver, trigger=args.trigger)
        simulator = make_simulator(build_diagram(sc, args.controller), sc)
        simulator.AdvanceTo(args.duration)
    return {"wall_s": time.perf_counter() - t0}


def summarise_pyspy(path: str, under: str | None = None, depth: int = 1) -> dict:
    """Shares of a py-spy ``--format raw`` profile (``--native``): per Python callback of the
    simulator or solver (the first ``depth`` project frames of a stack), the rest by its innermost
    frame; with ``under``, only the stacks with a frame containing that text (e.g. the line of
    ``AdvanceTo``)."""
    counts: dict = {}
    total = 0
    for line in open(path):
        stack, _, n = line.rstrip().rpartition(" ")
        n = int(n)
        frames = stack.split(";")
        if under is not None and not any(under in f for f in frames):
            continue
        total += n
        own = [f for f in frames if "drake_etnmpc/" in f][:depth]
        key = None
        if own:
            key = " > ".join(f"{f.rpartition(' (')[2].split('/')[-1].split(':')[0]}:{f.rpartition(' (')[0].strip()}"
                             for f in own)
        if key is None:
            key = "outside the package: " + frames[-1][:80]
        counts[key] = counts.get(key, 0) + n
    return {"samples": total, "shares": {k: v / total for k, v in sorted(counts.items(), key=lambda kv: -kv[1])}}


def summarise_solve(path: str) -> dict:
    """Shares of a py-spy profile of ``solve --plain`` inside ``PayloadNmpc.solve``, grouped by
    what the time is spent on: the step of ``solve`` (warm start, cost update, linearisation,
    violation, ...) and, inside the program's ``solve``, Drake's ``Solve`` (the solver and
    Drake's per-solve program set-up) apart from the Python constraint callbacks it makes."""
    counts: dict = {}
    total = 0

    def fname(f):
        return f.rpartition(" (")[0].strip().split(".")[-1]

    for line in open(path):
        stack, _, n = line.rstrip().rpartition(" ")
        n = int(n)
        frames = stack.split(";")
        top = [i for i, f in enumerate(frames) if "PayloadNmpc.solve " in f]
        if not top:
            continue
        total += n
        own = [f for f in frames[top[0] + 1:] if "drake_etnmpc/" in f]
        if not own:
            key = "PayloadNmpc.solve itself"
        elif fname(own[0]) == "solve":  # SqpProgram.solve / NlpProgram.solve
            inner = [fname(f) for f in own[1:]]
            if "__call__" in inner:
                key = "constraint callbacks (BlockEvaluator, model)"
            elif inner:
                key = inner[0]
            else:
                key = "Drake Solve: solver + Drake's program set-up"
        else:
            key = fname(own[0])
        counts[key] = counts.get(key, 0) + n
    return {"samples": total, "shares": {k: v / total for k, v in sorted(counts.items(), key=lambda kv: -kv[1])}}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("solve")
    s.add_argument("--solver", default="osqp")
    s.add_argument("--quads", type=int, default=4)
    s.add_argument("--horizon", type=int, default=None)
    s.add_argument("--repeats", type=int, default=40)
    lp = sub.add_parser("loop")
    lp.add_argument("--scenario", default="paper-circle")
    lp.add_argument("--controller", default="etnmpc")
    lp.add_argument("--solver", default=None)
    lp.add_argument("--trigger", default=None)
    lp.add_argument("--duration", type=float, default=15.0)
    for q in (s, lp):
        q.add_argument("--plain", action="store_true", help="no cProfile (run under py-spy)")
    sm = sub.add_parser("pyspy", help="summarise a py-spy --format raw profile")
    sm.add_argument("path")
    sm.add_argument("--under", help="only stacks with a frame containing this text")
    sm.add_argument("--depth", type=int, default=1, help="project frames per key")
    sm.add_argument("--solve", action="store_true", help="group a solve profile (summarise_solve)")
    a = p.parse_args(argv)
    if a.what == "pyspy":
        res = summarise_solve(a.path) if a.solve else summarise_pyspy(a.path, a.under, a.depth)
    elif a.plain:
        res = run_plain(a)
    elif a.what == "solve":
        res = profile_solves(a.solver, a.quads, a.repeats, a.horizon)
    else:
        res = profile_loop(a.controller, a.solver, a.trigger, a.duration, a.scenario)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
