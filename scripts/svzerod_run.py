#!/usr/bin/env python3
"""Run svZeroDSolver (the `svzerod` Python package) on a JSON model and write its result CSV.

    svzerod_run.py MODEL.json OUT.csv [--repeat N]

Used by cusp's tests (lpn/tests/svzerod_python.rs) as the peer to compare against, and by the
benchmark (BENCHMARKS.md, svZeroD engine). With --repeat N the model is solved N times and the wall
time of each solve (model parsing included, Python start-up excluded) is printed, one
`solve_ms <value>` line each.
"""
import argparse
import json
import sys
import time


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model")
    ap.add_argument("out")
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    try:
        import svzerod
    except ImportError as e:  # the caller prints this
        print(f"svzerod not importable: {e}", file=sys.stderr)
        return 3
    with open(a.model) as f:
        config = json.load(f)
    result = None
    for _ in range(max(1, a.repeat)):
        t0 = time.perf_counter()
        result = svzerod.simulate(config)
        print(f"solve_ms {(time.perf_counter() - t0) * 1e3:.4f}")
    result.to_csv(a.out, index=False, float_format="%.17g")
    return 0


if __name__ == "__main__":
    sys.exit(main())
