#!/usr/bin/env python3
"""Markdown tables from `voxcast-server bench keyblock --json` lines (docs/results/keyblock.md).

  tools/keyblock_tables.py BENCH.jsonl [BENCH2.jsonl ...]

Prints the encoding table (Tables 2.2-2.4) and the KeyImage table (Tables 2.5-2.6); lines
from several files (e.g. CPU and EGL runs) are listed one after another.
"""
import json
import sys


def rows(paths):
    out = []
    for path in paths:
        with open(path) as f:
            for line in f:
                line = line.strip()
                if line.startswith("{"):
                    j = json.loads(line)
                    if j.get("kind") == "keyblock" and "error" not in j:
                        out.append(j)
    return out


def block(j):
    return "×".join(str(b) for b in j["block"])


def psnr(j):
    v = j.get("psnr_range_db")
    return "lossless" if v is None else f"{v:.2f}"


def main(argv):
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    rs = rows(argv[1:])
    seen = set()
    print("| dataset | D_thres | block | KeyBlocks / blocks | space savings (eq. 2.8) | encode (s) | encode MB/s "
          "| PSNR range (dB) | peak resident KeyBlocks |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for j in rs:
        key = (j["dataset"], j["dthres"])
        if key in seen:
            continue
        seen.add(key)
        print(f"| {j['dataset']} | {j['dthres']:.2f} | {block(j)} | {j['keyblocks']} / {j['blocks']} "
              f"| {100 * j['space_savings']:.1f} % | {j['encode_s']:.2f} | {j['encode_mb_s']:.1f} "
              f"| {psnr(j)} | {j['peak_resident_keyblocks']} |")
    print()
    print("| dataset | D_thres | backend | regular (ms/frame) | KeyImage (ms/frame) | speed-up "
          "| KeyImages rendered / reused | E_A | E_T | E_A decoded | E_T decoded | inter-step E_A | inter-step E_T |")
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for j in rs:
        if j.get("render_speedup") is None:
            continue
        print(f"| {j['dataset']} | {j['dthres']:.2f} | {j['render']['backend']} | {j['regular_ms']:.1f} "
              f"| {j['keyimage_ms']:.1f} | {j['render_speedup']:.2f} "
              f"| {j['keyimages_rendered']} / {j['keyimages_reused']} | {j['e_a']:.1f} | {j['e_t']:.2f} "
              f"| {j['decoded_e_a']:.1f} | {j['decoded_e_t']:.2f} | {j['inter_step_e_a']:.1f} "
              f"| {j['inter_step_e_t']:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
