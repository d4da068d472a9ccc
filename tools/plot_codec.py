#!/usr/bin/env python3
"""Plots `voxcast-server bench codec --json` lines as SVG (no third-party modules).

  tools/plot_codec.py BENCH.jsonl DATASET OUT_PREFIX

writes OUT_PREFIX-psnr-vs-cr.svg and OUT_PREFIX-psnr-vs-decode.svg: PSNR (peak = range)
against compression ratio and against whole-study decode time (log scale), one colour per
codec. Lossless rows (infinite PSNR) are left out of both.
"""
import json
import math
import sys

COLOURS = {"esw": "#d62728", "esw+bound": "#e377c2", "esw+stages": "#ff7f0e", "esw+maxerr": "#9467bd",
           "esw+shared": "#bcbd22", "esw+shared+stages": "#17becf", "openjpeg": "#1f77b4",
           "zfp": "#2ca02c", "charls": "#8c564b", "zstd": "#7f7f7f"}


def load(path, dataset):
    rows = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line.startswith("{"):
                continue
            j = json.loads(line)
            if j.get("kind") != "codec" or j.get("dataset") != dataset or j.get("psnr_range_db") is None:
                continue
            rows.append(j)
    return rows


def svg(rows, xkey, xlabel, log_x, out):
    w, h, m = 640, 420, 60
    xs = [r[xkey] for r in rows]
    ys = [r["psnr_range_db"] for r in rows]
    fx = (lambda v: math.log10(v)) if log_x else (lambda v: v)
    x0, x1 = min(map(fx, xs)), max(map(fx, xs))
    y0, y1 = math.floor(min(ys) - 1), math.ceil(max(ys) + 1)
    if x1 == x0:
        x1 = x0 + 1
    px = lambda v: m + (fx(v) - x0) / (x1 - x0) * (w - 2 * m)
    py = lambda v: h - m - (v - y0) / (y1 - y0) * (h - 2 * m)
    p = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" font-family="sans-serif" font-size="11">',
         f'<rect width="{w}" height="{h}" fill="white"/>',
         f'<line x1="{m}" y1="{h-m}" x2="{w-m}" y2="{h-m}" stroke="black"/>',
         f'<line x1="{m}" y1="{m}" x2="{m}" y2="{h-m}" stroke="black"/>',
         f'<text x="{w/2}" y="{h-20}" text-anchor="middle">{xlabel}</text>',
         f'<text x="15" y="{h/2}" transform="rotate(-90 15 {h/2})" text-anchor="middle">PSNR, peak = range (dB)</text>']
    for k in range(6):
        yv = y0 + (y1 - y0) * k / 5
        p.append(f'<text x="{m-5}" y="{py(yv)+4:.1f}" text-anchor="end">{yv:.0f}</text>')
        xv = x0 + (x1 - x0) * k / 5
        label = f"{10 ** xv:.3g}" if log_x else f"{xv:.3g}"
        p.append(f'<text x="{m + (w - 2 * m) * k / 5:.1f}" y="{h-m+15}" text-anchor="middle">{label}</text>')
    seen = []
    for r in rows:
        c = COLOURS.get(r["codec"], "black")
        if r["codec"] not in seen:
            seen.append(r["codec"])
        p.append(f'<circle cx="{px(r[xkey]):.1f}" cy="{py(r["psnr_range_db"]):.1f}" r="4" fill="{c}" fill-opacity="0.8">'
                 f'<title>{r["codec"]} {json.dumps(r.get("params", {}))}</title></circle>')
    for i, name in enumerate(seen):
        p.append(f'<circle cx="{w-m-90}" cy="{m+10+i*16}" r="4" fill="{COLOURS.get(name, "black")}"/>')
        p.append(f'<text x="{w-m-80}" y="{m+14+i*16}">{name}</text>')
    p.append("</svg>")
    with open(out, "w") as f:
        f.write("\n".join(p) + "\n")


def main():
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    rows = load(sys.argv[1], sys.argv[2])
    if not rows:
        sys.exit(f"no lossy codec rows for dataset {sys.argv[2]}")
    svg(rows, "cr", "compression ratio", False, sys.argv[3] + "-psnr-vs-cr.svg")
    svg(rows, "decode_s", "whole-study decode time (s, log scale)", True, sys.argv[3] + "-psnr-vs-decode.svg")


if __name__ == "__main__":
    main()
