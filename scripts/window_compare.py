#!/usr/bin/env python3
"""Compare two `cusp run` directories of one scene over a time window (BENCHMARKS.md tables).

    python3 scripts/window_compare.py A_DIR B_DIR [--from 0.0] [--to 0.3] [--every 10]

Reads pressures_flows.csv and slice_integrals.csv of each (standard library only), keeps the
rows with from < t ≤ to, and prints a Markdown table: steps in the window (CSV rows × `every`,
the scene's `output.every`), forward volume ∫max(q_lv, 0) dt and net volume ∫q_lv dt
(trapezoid), peak inlet flow, peak transvalvular gradient, the sustained gradient (the mean
gradient while q_lv exceeds half its peak, docs/study.md) and per slice the peaks of I1, I2,
IR over the window, U_T the window's largest Q/A (as `metrics::SliceSeries::metrics` forms
them over a run). The last column is B's change relative to A.
"""
import argparse
import csv
import math


def rows_of(path, t0, t1):
    with open(path, newline="") as f:
        out = []
        for row in csv.DictReader(f):
            r = {k: float(v) for k, v in row.items()}
            if t0 < r["t_s"] <= t1:
                out.append(r)
        return out


def trapezoid(rows, f):
    return sum(0.5 * (f(a) + f(b)) * (b["t_s"] - a["t_s"]) for a, b in zip(rows, rows[1:]))


def quantities(d, t0, t1, every):
    pf = rows_of(f"{d}/pressures_flows.csv", t0, t1)
    if not pf:
        raise SystemExit(f"{d}: no rows of pressures_flows.csv in ({t0}, {t1}] s")
    q = {
        "steps": len(pf) * every,
        "forward volume (ml)": trapezoid(pf, lambda r: max(r["q_lv_ml_s"], 0.0)),
        "net volume (ml)": trapezoid(pf, lambda r: r["q_lv_ml_s"]),
        "peak q_lv (ml/s)": max(r["q_lv_ml_s"] for r in pf),
        "peak gradient (mmHg)": max(r["gradient_mmHg"] for r in pf),
    }
    half = 0.5 * q["peak q_lv (ml/s)"]
    sustained = [r["gradient_mmHg"] for r in pf if r["q_lv_ml_s"] > half]
    q["sustained gradient (mmHg)"] = sum(sustained) / len(sustained) if sustained else math.nan
    si = rows_of(f"{d}/slice_integrals.csv", t0, t1)
    names = sorted({k.split(":")[0] for k in (si[0] if si else {}) if ":" in k})
    for s in names:
        u_t = max(r[f"{s}:flow_ml_s"] / r[f"{s}:area_cm2"] for r in si)
        if u_t <= 0.0:
            continue
        i1 = max(math.sqrt(r[f"{s}:normal_sq"] / (u_t * u_t * r[f"{s}:area_cm2"])) for r in si)
        i2 = max(math.sqrt(r[f"{s}:tangential_sq"] / (u_t * u_t * r[f"{s}:area_cm2"])) for r in si)
        ir = max(r[f"{s}:reverse_area_cm2"] / r[f"{s}:area_cm2"] for r in si)
        q[f"{s} I1 / I2 / IR peaks"] = (i1, i2, ir)
    return q


def fmt(v):
    if isinstance(v, tuple):
        return " / ".join(f"{x:.4f}" for x in v)
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def change(a, b):
    if isinstance(a, tuple):
        return " / ".join(f"{(y - x) / abs(x) * 100:+.2f} %" if x else "n/a" for x, y in zip(a, b))
    return f"{(b - a) / abs(a) * 100:+.2f} %" if a else "n/a"


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a")
    p.add_argument("b")
    p.add_argument("--from", dest="t0", type=float, default=0.0)
    p.add_argument("--to", dest="t1", type=float, default=0.3)
    p.add_argument("--every", type=int, default=10, help="CSV row every this many steps (output.every)")
    o = p.parse_args()
    qa, qb = quantities(o.a, o.t0, o.t1, o.every), quantities(o.b, o.t0, o.t1, o.every)
    print(f"| over {o.t0}–{o.t1} s | A | B | B against A |")
    print("| --- | --- | --- | --- |")
    for k in qa:
        if k in qb:
            print(f"| {k} | {fmt(qa[k])} | {fmt(qb[k])} | {change(qa[k], qb[k])} |")


if __name__ == "__main__":
    main()
