"""Parameter sweeps and randomised robustness suites on dask.distributed.

::

    drake-etnmpc sweep --scenario paper-circle --param trigger.alpha=0.01,0.05,0.1 --param seed=0:50
                       [--controller geometric] [--duration 8] [--workers 2 | --scheduler tcp://host:8786]
                       [--out out/sweep]
    drake-etnmpc sweep --suite robustness [--workers 2] [--out out/robustness]

The runs are the cross product of the ``--param`` values (in the order given,
the last parameter varying fastest). Every run is a pure function of its
parameters: :func:`run_one` builds the scenario from the base scenario's TOML
tree and the parameters, simulates it and returns one row, so the same
parameters give the same row on any worker (wall times aside).

Parameter paths (``--param PATH=VALUES``):

* ``section.key``: any scenario key (``docs/scenario-keys.md``), e.g.
  ``trigger.alpha``, ``payload.mass``, ``wind.amplitude``, ``nmpc.solver``;
* ``seed``: the scenario's ``seed`` (measurement noise, message loss, injected
  solver failures) and the seed of the random perturbations below;
* ``controller``: ``etnmpc``, ``periodic-nmpc`` or ``geometric`` (overrides ``--controller``);
* ``n_quads``: the team size; attachment points become a regular polygon on the
  base scenario's attachment circle (mean horizontal radius and height, the
  first point's angle), every cable the base's mean length;
* random perturbations, drawn from ``default_rng([seed, 4, j])`` (stream ``j``
  per perturbation, so adding one does not change the others):

  - ``mass_jitter = a``: the plant's payload mass and inertia ×U(1 − a, 1 + a)
    (``[mismatch] payload_mass_factor``; the controllers keep the nominal model);
  - ``attachment_jitter = d`` (m): every true attachment point moves by
    U(−d, d) per axis (``[mismatch] attachment_offsets``);
  - ``gust_jitter = A`` (N): a 1−cos ``[wind]`` gust of amplitude U(0, A),
    direction of azimuth U(0, 2π) and elevation U(−15°, 15°), start
    U(1 s, max(1 s, 0.6 × duration)), length U(0.5, 2) s;
  - ``force_jitter = F`` (N): a constant ``[disturbance] force`` of magnitude
    U(0, F) in a direction uniform on the sphere, all run.

VALUES: a comma-separated list (numbers, strings, ``true``/``false``; TOML
arrays like ``[0.0, 1.0]`` stay whole) or an integer range ``start:stop[:step]``
(half-open, as in Python: ``0:50`` is 0 … 49).

Outputs in ``--out``: ``sweep.csv`` and ``sweep.json`` (one row per run:
parameters, the drawn perturbations and the main summary fields, plus
``crashed`` / ``error``), ``worst_cases.csv`` (the ten largest position RMSEs)
and ``sweep.png``. A run that raises is a row with ``crashed = true``; a
non-finite state or metric sets ``has_nan``.
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

from drake_etnmpc.config.params import CONTROLLERS, polygon_attachments, ScenarioError
from drake_etnmpc.config.scenario import Scenario
from drake_etnmpc.config.loading import load_scenario, scenario_from_dict
from drake_etnmpc.config.schema import section_keys
from drake_etnmpc.core.text import first_line

__all__ = [
    "SPECIAL_PARAMS",
    "PERTURBATIONS",
    "SUITES",
    "ROW_FIELDS",
    "parse_param",
    "expand_grid",
    "make_run_specs",
    "make_scenario",
    "run_one",
    "run_sweep",
    "write_sweep",
    "sweep_report",
]

PERTURBATIONS = ("mass_jitter", "attachment_jitter", "gust_jitter", "force_jitter")
SPECIAL_PARAMS = ("seed", "controller", "n_quads") + PERTURBATIONS
MAX_RUNS = 100_000
STREAM_PERTURB = 4

#: Built-in sweep specifications (``drake-etnmpc sweep --suite NAME``).
SUITES = {
    "robustness": {
        "description": "210 seeded runs: payload mass ±30 % and attachment points ±2 cm unknown to the "
                       "controllers, a random 1-cos gust up to 0.5 N and a constant force up to 0.2 N, "
                       "N in {3, 4, 6}; geometric controller, 8 s of paper-circle",
        "scenario": "paper-circle",
        "controller": "geometric",
        "duration": 8.0,
        "params": [("n_quads", [3, 4, 6]), ("seed", list(range(70))), ("mass_jitter", [0.3]),
                   ("attachment_jitter", [0.02]), ("gust_jitter", [0.5]), ("force_jitter", [0.2])],
    },
    "robustness-small": {
        "description": "the robustness suite's settings, 6 runs of 3 s (the test suite's version)",
        "scenario": "paper-circle",
        "controller": "geometric",
        "duration": 3.0,
        "params": [("n_quads", [3, 4, 6]), ("seed", [0, 1]), ("mass_jitter", [0.3]),
                   ("attachment_jitter", [0.02]), ("gust_jitter", [0.5]), ("force_jitter", [0.2])],
    },
}

#: Summary fields copied into every row.
SUMMARY_FIELDS = (
    "payload_position_rmse_m", "payload_position_max_error_m", "payload_position_rmse_after_settle_m",
    "payload_attitude_rmse_rad", "nmpc_solves", "nmpc_failures", "messages_sent", "messages_lost",
    "slack_events", "thrust_saturation_fraction", "min_cable_tension_n", "max_cable_tension_n",
    "min_inter_robot_distance_m", "min_obstacle_clearance_m", "max_cable_length_error_m", "completed",
    "stopped_because", "finite", "wall_time_s",
)
#: Columns of the drawn perturbations.
PERTURBATION_FIELDS = ("payload_mass_factor", "max_attachment_offset_m", "gust_amplitude_n", "gust_t_start_s",
                       "disturbance_force_n")
ROW_FIELDS = ("index", "scenario", "controller", "n_quads", "duration_s") + PERTURBATION_FIELDS + SUMMARY_FIELDS + (
    "crashed", "has_nan", "error")


# --------------------------------------------------------------------------- parameters


def _split_values(text: str) -> list[str]:
    """Split on commas outside brackets/quotes."""
    out, depth, quote, cur = [], 0, None, []
    for ch in text:
        if quote:
            cur.append(ch)
            if ch == quote:
                quote = None
            continue
        if ch in "\"'":
            quote = ch
        elif ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text  # a bare word: a string (controller names, solver names, ...)


def _check_path(path: str) -> None:
    if path in SPECIAL_PARAMS:
        return
    section, dot, key = path.partition(".")
    keys = section_keys()
    if not dot or section not in keys or section == "obstacles":
        known = ", ".join(sorted(s for s in keys if s != "obstacles"))
        raise ScenarioError(f"--param {path}: not a parameter (use section.key with a section of {known}, "
                            f"or one of {', '.join(SPECIAL_PARAMS)})")
    if key not in keys[section]:
        raise ScenarioError(f"--param {path}: [{section}] has no key {key!r} (known: {', '.join(keys[section])})")


def parse_param(text: str) -> tuple[str, list]:
    """``"trigger.alpha=0.01,0.05"`` -> ``("trigger.alpha", [0.01, 0.05])``; ``"seed=0:3"`` -> ``("seed", [0, 1, 2])``.

    Raises:
        ScenarioError: no ``=``, an unknown path, no values or a bad range; the
            message starts with ``--param`` and the text.
    """
    path, eq, values = text.partition("=")
    path, values = path.strip(), values.strip()
    if not eq or not path:
        raise ScenarioError(f"--param {text!r}: must be PATH=VALUES, e.g. trigger.alpha=0.01,0.05 or seed=0:50")
    _check_path(path)
    if not values:
        raise ScenarioError(f"--param {text!r}: no values after '='")
    if ":" in values and "[" not in values and '"' not in values and "'" not in values:
        parts = values.split(":")
        try:
            nums = [int(p) for p in parts]
        except ValueError:
            raise ScenarioError(f"--param {text!r}: a range is start:stop[:step] with whole numbers") from None
        if len(nums) not in (2, 3) or (len(nums) == 3 and nums[2] <= 0):
            raise ScenarioError(f"--param {text!r}: a range is start:stop[:step] with a positive step")
        vals = list(range(*nums))
        if not vals:
            raise ScenarioError(f"--param {text!r}: the range is empty (stop is exclusive)")
        return path, vals
    parts = _split_values(values)
    if any(p == "" for p in parts):
        raise ScenarioError(f"--param {text!r}: an empty value")
    return path, [_parse_value(p) for p in parts]


def expand_grid(params: list[tuple[str, list]]) -> list[dict]:
    """The cross product of ``[(path, values), ...]`` as dicts, last path varying fastest."""
    paths = [p for p, _ in params]
    if len(set(paths)) != len(paths):
        dup = next(p for p in paths if paths.count(p) > 1)
        raise ScenarioError(f"--param {dup}: given twice")
    n = math.prod(len(v) for _, v in params) if params else 1
    if n > MAX_RUNS:
        raise ScenarioError(f"--param: {n} runs, more than {MAX_RUNS}")
    return [dict(zip(paths, combo)) for combo in itertools.product(*[v for _, v in params])]


# --------------------------------------------------------------------------- one run


def _uniform_rng(seed: int, j: int):
    return np.random.default_rng([int(seed), STREAM_PERTURB, j])


def _team_polygon(tree: dict, n: int) -> dict:
    base = scenario_from_dict(tree).system
    r = base.attachments
    radius = float(np.mean(np.hypot(r[:, 0], r[:, 1])))
    z = float(np.mean(r[:, 2]))
    phase = float(np.arctan2(r[0, 1], r[0, 0]))
    cables = {"attachments": polygon_attachments(n, radius, z, phase).tolist(),
              "lengths": [float(np.mean(base.cable_lengths))] * n}
    return cables


def make_scenario(base_tree: dict, params: dict, *, duration: float | None = None) -> tuple[Scenario, dict]:
    """The scenario of one run and the perturbations drawn for it.

    Args:
        base_tree: TOML tree of the base scenario (``Scenario.raw`` plus ``name``).
        params: ``{path: value}`` of this run (see the module docstring).
        duration: the run's duration (s), for the gust's start time; default the scenario's.

    Returns:
        ``(scenario, drawn)``, ``drawn`` the values of :data:`PERTURBATION_FIELDS`.

    Raises:
        ScenarioError: a bad value; the message names the parameter.
    """
    tree = {k: (dict(v) if isinstance(v, dict) else v) for k, v in base_tree.items()}
    for path, value in params.items():
        if path in SPECIAL_PARAMS:
            continue
        section, _, key = path.partition(".")
        tree.setdefault(section, {})
        if not isinstance(tree[section], dict):
            raise ScenarioError(f"--param {path}: [{section}] is not a table in the base scenario")
        tree[section][key] = value
    seed = params.get("seed", tree.get("seed", 0))
    if "seed" in params:
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ScenarioError(f"--param seed={seed}: must be a whole number >= 0")
        tree["seed"] = seed
    if "n_quads" in params:
        n = params["n_quads"]
        if isinstance(n, bool) or not isinstance(n, int) or not 3 <= n <= 16:
            raise ScenarioError(f"--param n_quads={n}: must be a whole number from 3 to 16")
        try:
            tree["cables"] = _team_polygon(tree, n)
        except ScenarioError as e:
            raise ScenarioError(f"--param n_quads={n}: {e}") from None
    for name in PERTURBATIONS:
        if name in params:
            v = params[name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ScenarioError(f"--param {name}={v}: must be a number >= 0")
    if params.get("mass_jitter", 0) >= 1:
        raise ScenarioError(f"--param mass_jitter={params['mass_jitter']}: must be below 1")
    drawn = dict.fromkeys(PERTURBATION_FIELDS)
    try:
        nominal = scenario_from_dict(tree)
    except ScenarioError as e:
        raise ScenarioError(f"--param {_describe(params)}: {e}") from None
    n = nominal.n_quads
    if duration is None:
        duration = nominal.simulation.duration
    mm = dict(tree.get("mismatch", {}))
    if params.get("mass_jitter"):
        a = float(params["mass_jitter"])
        mm["payload_mass_factor"] = float(_uniform_rng(seed, 0).uniform(1.0 - a, 1.0 + a))
    if params.get("attachment_jitter"):
        d = float(params["attachment_jitter"])
        mm["attachment_offsets"] = _uniform_rng(seed, 1).uniform(-d, d, size=(n, 3)).tolist()
    if mm:
        tree["mismatch"] = mm
    if params.get("gust_jitter"):
        rng = _uniform_rng(seed, 2)
        amp = float(rng.uniform(0.0, float(params["gust_jitter"])))
        az, el = rng.uniform(0.0, 2.0 * np.pi), np.radians(rng.uniform(-15.0, 15.0))
        t0 = float(rng.uniform(1.0, max(1.0, 0.6 * float(duration))))
        tree["wind"] = {"amplitude": amp, "direction": [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)],
                        "t_start": t0, "duration": float(rng.uniform(0.5, 2.0)), "shape": "1-cos"}
    if params.get("force_jitter"):
        rng = _uniform_rng(seed, 3)
        u = rng.standard_normal(3)
        u /= np.linalg.norm(u)
        tree["disturbance"] = dict(tree.get("disturbance", {}),
                                   force=(u * rng.uniform(0.0, float(params["force_jitter"]))).tolist())
    try:
        scen = scenario_from_dict(tree)
    except ScenarioError as e:
        raise ScenarioError(f"--param {_describe(params)}: {e}") from None
    mis = scen.mismatch
    off = np.asarray(mis.attachment_offsets, dtype=float).reshape(-1, 3)
    drawn.update(payload_mass_factor=float(mis.payload_mass_factor),
                 max_attachment_offset_m=float(np.linalg.norm(off, axis=1).max()) if off.size else 0.0,
                 gust_amplitude_n=float(scen.wind.amplitude),
                 gust_t_start_s=float(scen.wind.t_start) if scen.wind.active else None,
                 disturbance_force_n=float(np.linalg.norm(scen.disturbance.force)))
    return scen, drawn


def _describe(params: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in params.items())


def _row_value(v):
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    return v


def run_one(spec: dict) -> dict:
    """Run one sweep point; never raises (an exception becomes ``crashed = True``).

    Args:
        spec: ``{"index", "base_tree", "params", "controller", "duration"}``
            (see :func:`make_run_specs`).

    Returns:
        The row: ``index``, the parameters, :data:`ROW_FIELDS`.
    """
    import logging

    logging.getLogger("drake").setLevel(logging.ERROR)  # solver warnings would flood worker logs
    params = spec["params"]
    controller = params.get("controller", spec["controller"])
    row = dict.fromkeys(ROW_FIELDS)
    row.update(index=spec["index"], controller=controller, crashed=False, has_nan=False, error="")
    row.update({f"param:{k}": v for k, v in params.items()})
    try:
        from drake_etnmpc.simulation import simulate

        scen, drawn = make_scenario(spec["base_tree"], params, duration=spec["duration"])
        row.update(drawn, scenario=scen.name, n_quads=scen.n_quads)
        res = simulate(scen, controller, spec["duration"])
        s = res.summary
        row["duration_s"] = s["duration_s"]
        for k in SUMMARY_FIELDS:
            row[k] = _row_value(s.get(k))
        nums = [row[k] for k in SUMMARY_FIELDS if isinstance(row[k], float)]
        row["has_nan"] = (not s.get("finite", True)) or any(not math.isfinite(v) for v in nums)
        if s.get("stopped_because"):
            row["crashed"] = True
            row["error"] = str(s["stopped_because"])
    except Exception as e:  # noqa: BLE001 - a sweep reports every failure as a row
        row["crashed"] = True
        row["error"] = f"{type(e).__name__}: {first_line(e, if_empty='')}"
    return row


def make_run_specs(scenario: str | Scenario, params: list[tuple[str, list]], *, controller: str = "geometric",
                   duration: float | None = None, solver: str | None = None,
                   robust: bool | None = None) -> list[dict]:
    """The run specifications of a sweep, every one validated (so bad input fails before any run).

    Args:
        scenario: base scenario (built-in name, TOML path or :class:`Scenario`).
        params: ``[(path, values), ...]`` (:func:`parse_param`).
        controller: default controller (a ``controller`` parameter overrides it).
        duration: simulated seconds per run (default the scenario's).
        solver: NMPC solver for every run (sets ``nmpc.solver``).
        robust: the robust variant for every run (sets ``nmpc.robust``; None: the scenario's).

    Returns:
        ``[{"index", "base_tree", "params", "controller", "duration"}, ...]``.
    """
    scen = load_scenario(scenario) if not isinstance(scenario, Scenario) else scenario
    base = dict(scen.raw)
    base["name"] = scen.name
    if scen.description:
        base["description"] = scen.description
    if solver is not None:
        base["nmpc"] = dict(base.get("nmpc", {}), solver=solver)
    if robust is not None:
        base["nmpc"] = dict(base.get("nmpc", {}), robust=bool(robust))
    if duration is None:
        duration = scen.simulation.duration
    if controller not in CONTROLLERS:
        raise ScenarioError(f"controller {controller!r}: must be one of {', '.join(CONTROLLERS)}")
    specs = []
    for i, p in enumerate(expand_grid(params)):
        c = p.get("controller", controller)
        if c not in CONTROLLERS:
            raise ScenarioError(f"--param controller={c}: must be one of {', '.join(CONTROLLERS)}")
        make_scenario(base, p, duration=duration)  # validate now
        specs.append({"index": i, "base_tree": base, "params": p, "controller": controller,
                      "duration": float(duration)})
    return specs


# --------------------------------------------------------------------------- running


def run_sweep(specs: list[dict], *, scheduler: str | None = None, workers: int = 2, progress: bool = False,
              on_row=None) -> tuple[list[dict], bool]:
    """Run ``specs`` and return ``(rows ordered by index, finished)``.

    Args:
        specs: from :func:`make_run_specs`.
        scheduler: address of a running dask scheduler; None: a ``LocalCluster``
            of ``workers`` processes with one thread each.
        workers: local worker processes; 0 runs sequentially in this process
            (no Dask).
        progress: a progress bar on stderr.
        on_row: called with each row as it arrives.

    ``finished`` is False when Ctrl-C stopped the sweep; the rows then hold the
    runs that completed (sequentially: and the interrupted one, ``crashed`` with
    ``error = "interrupted"``).
    """
    rows: list[dict] = []
    if scheduler is not None:
        _check_scheduler_address(scheduler)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(specs), unit="run", file=sys.stderr, leave=False, desc="sweep")

    def got(row):
        rows.append(row)
        if on_row is not None:
            on_row(row)
        if bar is not None:
            bar.update(1)

    finished = True
    try:
        if scheduler is None and workers == 0:
            for spec in specs:
                row = run_one(spec)
                got(row)
                if row["error"] == "interrupted":  # Ctrl-C, deferred by simulate(): stop here
                    finished = False
                    break
        else:
            _run_dask(specs, scheduler, workers, got)
    except KeyboardInterrupt:
        finished = False
    finally:
        if bar is not None:
            bar.close()
    rows.sort(key=lambda r: r["index"])
    return rows, finished


class SchedulerError(Exception):
    """The dask scheduler cannot be reached."""


def _check_scheduler_address(address: str, timeout: float = 5.0) -> None:
    """Refuse a malformed address, and a tcp/tls one where nothing listens, before dask tries it
    (a Client that failed to connect prints a traceback from its ``__del__`` at exit)."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme not in ("tcp", "tls"):
            return
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise SchedulerError(f"--scheduler {address}: not a scheduler address: {first_line(e)}") from None
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        raise SchedulerError(f"--scheduler {address}: cannot connect: {e.strerror or type(e).__name__}") from None


def _quiet_unraisable() -> None:
    """Silence the errors a half-constructed dask Client raises from ``__del__`` at exit."""
    previous = sys.unraisablehook

    def hook(unraisable):
        if "distributed" in getattr(type(unraisable.object), "__module__", "") or "Client" in repr(unraisable.object):
            return
        previous(unraisable)

    sys.unraisablehook = hook


def _start_local_cluster(LocalCluster, workers: int):
    """A LocalCluster whose worker processes ignore SIGINT: Ctrl-C in a terminal reaches the
    whole process group, and this process (not the workers) stops the sweep and closes them."""
    import logging
    import signal
    import threading

    # ":0": the scheduler's HTTP server (started even with None) on a free port, not on 8787,
    # where a second sweep or a user's dashboard made it warn "Port 8787 is already in use".
    kw = dict(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
              silence_logs=logging.CRITICAL)
    if threading.current_thread() is not threading.main_thread():
        return LocalCluster(**kw)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # inherited by the spawned workers
    try:
        return LocalCluster(**kw)
    finally:
        signal.signal(signal.SIGINT, previous)


def _run_dask(specs, scheduler, workers, got) -> None:
    import logging

    from dask.distributed import Client, LocalCluster, as_completed

    cluster = None
    if scheduler is not None:
        _check_scheduler_address(scheduler)
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError, ValueError) as e:
            _quiet_unraisable()
            raise SchedulerError(f"--scheduler {scheduler}: cannot connect: {first_line(e)}") from None
    else:
        cluster = _start_local_cluster(LocalCluster, workers)
        client = Client(cluster)
    futures = []
    try:
        futures = client.map(run_one, specs, key=[f"drake-etnmpc-run-{time.time_ns()}-{s['index']}" for s in specs],
                             pure=False, retries=0)
        by_key = {f.key: s for f, s in zip(futures, specs)}
        for fut in as_completed(futures):
            if fut.status == "finished":
                got(fut.result())
            else:  # the worker died (segfault, out of memory) or the task could not run
                spec = by_key[fut.key]
                exc = fut.exception()
                row = dict.fromkeys(ROW_FIELDS)
                row.update(index=spec["index"], controller=spec["params"].get("controller", spec["controller"]),
                           crashed=True, has_nan=False, error=f"worker: {type(exc).__name__}: {exc}")
                row.update({f"param:{k}": v for k, v in spec["params"].items()})
                got(row)
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        client.close()
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- output


def _columns(rows: list[dict]) -> list[str]:
    pcols = []
    for r in rows:
        for k in r:
            if k.startswith("param:") and k not in pcols:
                pcols.append(k)
    return ["index"] + pcols + [c for c in ROW_FIELDS if c != "index"]


def _header(col: str) -> str:
    """CSV header: a parameter's path, kept as ``param:PATH`` where it would clash with a result column."""
    name = col.removeprefix("param:")
    return col if (col.startswith("param:") and name in ROW_FIELDS) else name


def _csv_value(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return json.dumps(v)
    return v


def _json_value(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def sweep_report(rows: list[dict], *, n_planned: int, worst: int = 10) -> dict:
    """Counts (runs, crashes, NaNs, incomplete) and the ``worst`` rows by position RMSE."""
    def rmse(r):
        v = r.get("payload_position_rmse_m")
        return v if isinstance(v, float) and math.isfinite(v) else math.inf

    ranked = sorted(rows, key=rmse, reverse=True)  # crashed / NaN runs (rmse = inf) first
    ok = [r for r in rows if not r["crashed"]]
    vals = [rmse(r) for r in ok if rmse(r) != math.inf]
    maxe = [r["payload_position_max_error_m"] for r in ok
            if isinstance(r.get("payload_position_max_error_m"), float)]
    return {
        "runs_planned": n_planned,
        "runs": len(rows),
        "crashes": sum(1 for r in rows if r["crashed"]),
        "nans": sum(1 for r in rows if r["has_nan"]),
        "worst_rmse_m": max(vals) if vals else None,
        "median_rmse_m": float(np.median(vals)) if vals else None,
        "worst_max_error_m": max(maxe) if maxe else None,
        "worst": [r["index"] for r in ranked[:worst]],
    }


def write_sweep(rows: list[dict], out_dir, *, meta: dict, figure: bool = True) -> dict:
    """Write ``sweep.csv``, ``sweep.json``, ``worst_cases.csv`` and ``sweep.png``; returns the report."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols = _columns(rows)
    report = sweep_report(rows, n_planned=meta.get("runs_planned", len(rows)))

    def write_csv(path, rs):
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow([_header(c) for c in cols])
            for r in rs:
                w.writerow([_csv_value(r.get(c)) for c in cols])

    write_csv(out / "sweep.csv", rows)
    by_index = {r["index"]: r for r in rows}
    write_csv(out / "worst_cases.csv", [by_index[i] for i in report["worst"]])
    doc = {**meta, **report, "columns": cols,
           "rows": [{c: _json_value(r.get(c)) for c in cols} for r in rows]}
    (out / "sweep.json").write_text(json.dumps(doc, indent=1) + "\n")
    if figure and rows:
        _figure(rows, out / "sweep.png", title=meta.get("title", "sweep"))
    return report


def _figure(rows: list[dict], path: Path, *, title: str) -> None:
    from drake_etnmpc.analysis.style import save_figure  # matplotlib, Agg, loaded for the figure only
    import matplotlib.pyplot as plt

    group_cols = [c for c in _columns(rows) if c.startswith("param:") and c not in ("param:seed",)
                  and len({json.dumps(r.get(c)) for r in rows}) > 1]

    def group(r):
        return ", ".join(f"{c[6:]}={r.get(c)}" for c in group_cols) or "all runs"

    ok = [r for r in rows if not r["crashed"] and isinstance(r.get("payload_position_rmse_m"), float)]
    groups: dict[str, list] = {}
    for r in ok:
        groups.setdefault(group(r), []).append(r)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    ax = axes[0]
    names = list(groups)
    data = [[r["payload_position_rmse_m"] for r in groups[g]] for g in names]
    if data:
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(names) + 1), names, rotation=20 if len(names) > 3 else 0, ha="right"
                      if len(names) > 3 else "center", fontsize=8)
    ax.set_ylabel("payload position RMSE [m]")
    crashed = sum(1 for r in rows if r["crashed"])
    ax.set_title(f"{len(rows)} runs, {crashed} crashed, {sum(1 for r in rows if r['has_nan'])} with NaN")
    ax.grid(alpha=0.3)
    ax = axes[1]
    for g in names:
        xs = [r["payload_position_rmse_m"] for r in groups[g]]
        ys = [r["payload_position_max_error_m"] for r in groups[g]]
        ax.scatter(xs, ys, s=14, label=g, alpha=0.75)
    ax.set_xlabel("position RMSE [m]")
    ax.set_ylabel("max position error [m]")
    ax.set_title("every run")
    if 1 < len(names) <= 12:
        ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    save_figure(fig, path)
