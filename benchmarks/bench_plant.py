"""Benchmark of the cable-suspended payload plant; JSON on stdout.

    python benchmarks/bench_plant.py [--n 4 16] [--duration 5] [--repeats 3]

See drake_etnmpc/analysis/plant_bench.py for the cases and integrator settings.
"""
from __future__ import annotations

import argparse
import json
import sys


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, nargs="+", default=[4, 16], help="team sizes")
    parser.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per case (median reported)")
    args = parser.parse_args(argv)
    from drake_etnmpc.analysis.plant_bench import plant_benchmark

    result = plant_benchmark(tuple(args.n), args.duration, repeats=args.repeats)
    json.dump(result, sys.stdout, indent=2)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
