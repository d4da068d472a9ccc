#!/usr/bin/env python3
"""Markdown tables from `voxcast-server bench codec --json` lines (docs/results/esw.md).

  tools/codec_tables.py BENCH.jsonl

Every table carries the error's tail beside PSNR and the maximum: p99, p99.9 and the 4^3
cubes off by more than the dataset's default ESW bound (docs/results/esw.md, "Speckle").
"""
import json
import sys


def rows(path):
    out = []
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line.startswith("{"):
                j = json.loads(line)
                if j.get("kind") == "codec" and "error" not in j:
                    out.append(j)
    return out


def fmt(v, nd=2):
    if v is None:
        return "lossless"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def setting(r):
    p = r.get("params", {})
    c = r["codec"]
    if c.startswith("esw"):
        s = f"θ1 {p.get('theta1'):g}, refine {p.get('refine')}"
        if p.get("stages", 1) > 1:
            s += f", {p['stages']} stages"
        if "max_error" in p:
            s += f", max error {p['max_error']:g}"
        elif "max_error_of_range" in p:
            s += f", bound 1/{round(1 / p['max_error_of_range'])} of range ({r.get('max_error_bound', 0):g})"
        if p.get("entropy") == "none":
            s += ", no zstd"
        return s
    if c == "openjpeg":
        return "lossless 5/3" if p.get("mode") == "lossless" else f"9/7 at CR {p.get('target_cr', 0):.1f}"
    if c == "zfp":
        return f"rate {p.get('rate', 0):.3f} bits"
    if c == "charls":
        return f"near {p.get('near', 0)}"
    if c == "zstd":
        return f"level {p.get('level')}"
    return json.dumps(p)


def table(title, rs, cols):
    print(f"\n### {title}\n")
    print("| " + " | ".join(c[0] for c in cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rs:
        print("| " + " | ".join(c[1](r) for c in cols) + " |")


COMMON = [
    ("codec", lambda r: r["codec"]),
    ("setting", setting),
    ("CR", lambda r: fmt(r["cr"])),
    ("PSNR range (dB)", lambda r: fmt(r.get("psnr_range_db"))),
    ("PSNR bits (dB)", lambda r: fmt(r.get("psnr_bits_db"))),
    ("max err", lambda r: fmt(r.get("max_abs_err"), 0)),
    ("encode (s)", lambda r: fmt(r["encode_s"])),
    ("decode (s)", lambda r: fmt(r["decode_s"], 3)),
    ("decode MB/s", lambda r: fmt(r.get("decode_mb_s"), 0)),
    ("32³ brick (µs)", lambda r: fmt(r.get("block_decode_us"), 1)),
    ("4³ cube (µs)", lambda r: fmt(r.get("cube_decode_us"), 2) if r.get("cube_decode_us") else "–"),
]


# The tail under the maximum (stored units), the 4^3 cubes off by more than the dataset's
# default ESW bound (cube_bound), and the cubes brighter than the original in and around them
# by more than the bound or half of it: the speckle of issue 20.
TAIL = [
    ("p99", lambda r: fmt(r.get("abs_err_p99"), 0) if "abs_err_p99" in r else "–"),
    ("p99.9", lambda r: fmt(r.get("abs_err_p999"), 0) if "abs_err_p999" in r else "–"),
    ("cubes > bound", lambda r: f"{r['cubes_over_bound']} ({100 * r['cubes_over_bound_fraction']:.2f} %)"
     if "cubes_over_bound" in r else "–"),
    ("bright > bound, > bound/2", lambda r: f"{r['bright_cubes_over_bound']}, {r['bright_cubes_over_half_bound']}"
     if "bright_cubes_over_bound" in r else "–"),
]


def with_tail(cols):
    """cols with TAIL after the "max err" column."""
    i = next(k for k, c in enumerate(cols) if c[0] == "max err") + 1
    return cols[:i] + TAIL + cols[i:]


def main():
    rs = rows(sys.argv[1])
    datasets = []
    for r in rs:
        if r["dataset"] not in datasets:
            datasets.append(r["dataset"])
    for d in datasets:
        ds = [r for r in rs if r["dataset"] == d]
        main_rows = [r for r in ds if "experiment" not in r]
        if main_rows:
            bound = main_rows[0].get("cube_bound")
            table(f"{d}: ESW, its modes and the peers" + (f" (cube bound {bound:g})" if bound else ""), main_rows,
                  with_tail(COMMON) + [("CR before zstd", lambda r: fmt(r.get("cr_no_entropy")) if "cr_no_entropy" in r else "–"),
                            ("Type 1", lambda r: fmt(r.get("type1_fraction"), 3) if "type1_fraction" in r else "–")])
        for exp, title in [("theta1", "Experiment 4: the θ1 sweep"), ("refine", "Experiment 5: LBG refinement")]:
            er = [r for r in ds if r.get("experiment") == exp]
            if er:
                table(f"{d}: {title}", er, COMMON[:3] + [COMMON[3], COMMON[5], TAIL[1], TAIL[3],
                                                          ("Type 1", lambda r: fmt(r["type1_fraction"], 3)),
                                                          COMMON[6], COMMON[7]])
        t32 = [r for r in ds if r.get("experiment") == "table3.2"]
        if t32:
            table(f"{d}: Table 3.2 (no threshold, first frame the only key frame)", t32,
                  [("scheme", lambda r: r["scheme"]), COMMON[2], COMMON[3], COMMON[4], COMMON[6],
                   ("search s", lambda r: fmt(r["search_s"])), ("points/block", lambda r: fmt(r["search_points_per_block"], 1))]
                  + ([("true vector", lambda r: fmt(r.get("true_vector_fraction"), 3))] if "true_vector_fraction" in t32[0] else []))
        t33 = [r for r in ds if r.get("experiment") in ("table3.2", "table3.3") and r.get("predicted_frames", 0) > 0]
        fs = [r for r in t33 if r["scheme"] == "ESW-FS(VOR)"]
        if t33 and fs:
            base = fs[0]
            rows33 = [base] + [r for r in t33 if r.get("experiment") == "table3.3"]
            table(f"{d}: Table 3.3 (VOR, search points per block and speed-up against FS)", rows33,
                  [("search", lambda r: r["scheme"].replace("ESW-", "")),
                   ("points/block", lambda r: fmt(r["search_points_per_block"], 2)),
                   ("point ratio", lambda r: fmt(base["search_points_per_block"] / r["search_points_per_block"], 1)),
                   ("speed-up (search time)", lambda r: fmt(base["search_s"] / r["search_s"], 1)),
                   COMMON[3],
                   ("ΔPSNR vs FS", lambda r: fmt(r["psnr_range_db"] - base["psnr_range_db"]))]
                  + ([("true vector", lambda r: fmt(r.get("true_vector_fraction"), 3))] if "true_vector_fraction" in base else []))
        dr = [r for r in ds if r.get("experiment") == "defaults" or (r["codec"] != "esw" and "experiment" not in r
                                                                      and d not in ("ct_chest_lidc0314",))]
        if dr and d != "ct_chest_lidc0314":
            table(f"{d}: the thesis's defaults (CCS, θ1 100, θ2 300, key frame every 8), the shipped default "
                  "(esw+bound) and peers per frame", dr, with_tail(COMMON))
        sp = [r for r in ds if r.get("experiment") == "speckle"]
        if sp:
            table(f"{d}: speckle (cube bound {sp[0].get('cube_bound', 0):g})", sp,
                  with_tail(COMMON[:6]) + [("corrected", lambda r: fmt(r.get("corrected_fraction"), 4)
                                             if "corrected_fraction" in r else "–"),
                                            COMMON[7], COMMON[9]])


if __name__ == "__main__":
    main()
