#!/usr/bin/env python3
"""Markdown table of finished `cusp run` directories (one row per run), for BENCHMARKS.md.

    python3 scripts/beat_table.py out/aorta-tricuspid out/aorta-lc-rc ...

Reads each directory's summary.json and pressures_flows.csv (standard library only). Columns:
wall time; cardiac output, stroke volume and peak flow of the summarised beat; peak and mean
systolic ("sustained") transvalvular gradient; regurgitant volume over the beat and after
t = 0.2 s (the start-up transient excluded); mean inlet flow while the valve should be closed
(sealing) and its mean over 0.25–0.5 s; aortic pressure range after 0.2 s; max |u|; the wall's largest excursion; then the
I1 / I2 / IR peaks per slice.
"""
import csv
import json
import sys
from pathlib import Path


def rows_of(path):
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        return [{k: float(v) for k, v in row.items()} for row in r]


def after(rows, t0, key):
    return [r[key] for r in rows if r["t_s"] > t0]


def backflow_ml(rows, t0):
    """∫ max(−q_lv, 0) dt for t > t0, trapezoid over the CSV rows (ml)."""
    v = 0.0
    pts = [(r["t_s"], max(-r["q_lv_ml_s"], 0.0)) for r in rows if r["t_s"] > t0]
    for (ta, qa), (tb, qb) in zip(pts, pts[1:]):
        v += 0.5 * (qa + qb) * (tb - ta)
    return v


def main(dirs):
    head = ("| run | wall (min) | CO (L/min) | SV (ml) | peak Q (ml/s) | peak / mean systolic gradient (mmHg) "
            "| regurgitant (ml): beat / after 0.2 s | sealing: mean q while P_LV < P_Ao / over 0.25–0.5 s (ml/s) | P_Ao after 0.2 s max / min (mmHg) "
            "| max \\|u\\| (cm/s) | wall excursion (cm) | I1 / I2 / IR peaks per slice |")
    print(head)
    print("|" + " --- |" * (head.count("|") - head.count("\\|") - 1))
    for d in map(Path, dirs):
        s = json.loads((d / "summary.json").read_text())
        rows = rows_of(d / "pressures_flows.csv")
        pao = after(rows, 0.2, "p_aorta_mmHg") or [float("nan")]
        dia = [r["q_lv_ml_s"] for r in rows if 0.25 <= r["t_s"] <= 0.5]
        dia_mean = sum(dia) / len(dia) if dia else float("nan")
        wall = next((e[1] for e in s["max_target_excursion"] if e[0] == "aorta"), float("nan"))
        sl = "; ".join(f"{n.split(' ')[0]} {i1:.2f}/{i2:.2f}/{ir:.2f}" for n, _, i1, i2, ir in s["slices"])
        print(
            f"| {d.name} | {s['wall_seconds'] / 60:.0f} | {s['cardiac_output_l_min']:.2f} | {s['stroke_volume_ml']:.1f} "
            f"| {s['peak_flow_ml_s']:.0f} | {s['peak_gradient_mmhg']:.1f} / {s['mean_systolic_gradient_mmhg']:.1f} "
            f"| {s['regurgitant_volume_ml']:.2f} / {backflow_ml(rows, 0.2):.2f} | {s['closed_leak_ml_s']:.2f} / {dia_mean:+.2f} "
            f"| {max(pao):.0f} / {min(pao):.0f} | {s['max_velocity']:.0f} | {wall:.3f} | {sl} |"
        )


if __name__ == "__main__":
    if len(sys.argv) < 2:
        sys.exit("usage: beat_table.py RUN_DIR [RUN_DIR ...]  (directories written by `cusp run`)")
    main(sys.argv[1:])
