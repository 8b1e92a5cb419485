#!/usr/bin/env python3
"""Side-by-side wall time of `cusp lpn run` and svZeroDSolver's `svzerodsolver` on the same models.

    svzerod_bench.py --cusp target/release/cusp --svzerodsolver target/venv/bin/svzerodsolver \
        [--repeat 5] MODEL.json ...

Both are run as commands on the same file, each reading the JSON, solving, and writing its
result CSV (the same columns). The two are interleaved (cusp, svZeroD, cusp, svZeroD, ...) so
that load from other work on the machine hits both alike; the median of the repeats is
reported, with the ratio svZeroD / cusp (> 1: cusp is faster). Prints a Markdown table.
"""
import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time


def wall(cmd):
    t0 = time.perf_counter()
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    dt = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr.decode()[-400:]}")
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cusp", required=True)
    ap.add_argument("--svzerodsolver", required=True)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("models", nargs="+")
    a = ap.parse_args()
    out = tempfile.mkdtemp(prefix="svzerod-bench-")
    print(f"load average before: {os.getloadavg()[0]:.2f}; repeats: {a.repeat}; median wall time per run")
    print()
    print("| model | cusp (ms) | svZeroDSolver (ms) | svZeroD / cusp |")
    print("|---|---:|---:|---:|")
    ratios = []
    tot_c = tot_s = 0.0
    for m in a.models:
        name = os.path.splitext(os.path.basename(m))[0]
        tc, ts = [], []
        try:
            for _ in range(a.repeat):
                tc.append(wall([a.cusp, "lpn", "run", m, "-o", os.path.join(out, "c.csv")]))
                ts.append(wall([a.svzerodsolver, m, os.path.join(out, "s.csv")]))
        except RuntimeError as e:
            last = str(e).strip().splitlines()[-1]
            print(f"| {name} | {statistics.median(tc) * 1e3:.1f} | n/a: {last} | |" if tc else f"| {name} | failed: {last} | | |")
            continue
        c, s = statistics.median(tc), statistics.median(ts)
        tot_c += c
        tot_s += s
        ratios.append(s / c)
        print(f"| {name} | {c * 1e3:.1f} | {s * 1e3:.1f} | {s / c:.2f} |")
    gm = statistics.geometric_mean(ratios)
    print(f"| **all ({len(ratios)} models)** | {tot_c * 1e3:.1f} | {tot_s * 1e3:.1f} | {tot_s / tot_c:.2f} (geometric mean of ratios {gm:.2f}) |")
    print()
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
