"""Benchmark of the closed loop (the geometric controller's speed target); JSON on stdout.

    python benchmarks/bench_closed_loop.py [--scenario paper-circle] [--controller geometric]
                                           [--duration 15] [--repeats 3] [--baseline-rev REV]

Configurations, interleaved per repeat: ``baseline`` (allocator at every 256 Hz
quadrotor update), ``default`` (what ``simulate`` runs) and ``hold_128hz``; with
``--baseline-rev`` also the package at that git revision, which then becomes the
baseline of the ratios. See drake_etnmpc/analysis/loop_bench.py.
"""
from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="paper-circle")
    parser.add_argument("--controller", default="geometric")
    parser.add_argument("--duration", type=float, default=15.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per configuration (median reported)")
    parser.add_argument("--baseline-rev", default=None, help="git revision to compare against (becomes the baseline)")
    args = parser.parse_args(argv)
    from drake_etnmpc.analysis.loop_bench import closed_loop_benchmark

    result = closed_loop_benchmark(args.scenario, args.controller, args.duration, repeats=args.repeats,
                                   baseline_rev=args.baseline_rev)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
