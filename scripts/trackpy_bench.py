#!/usr/bin/env python3
"""trackpy on the frames written by the tracking bench: time per frame after warm-up (the
numba JIT excluded) and accuracy against truth.csv, printed as one JSON line.

The times are taken as the tracking bench takes its own: each round locates every frame
and links them, and locate and link each keep their least time over the rounds (the
machine's noise only ever adds). The mean length of a round's locating is printed too
(`round_s`): the comparison script gives it to our bench, whose rounds then last as long.

Usage: trackpy_bench.py DIR [--diameter 11] [--separation 5.5] [--minmass 0]
                            [--search-range 4] [--sphere-diameter 9.5] [--rounds 7]
"""
import argparse
import glob
import json
import os
import time

import numpy as np
import pandas as pd
import trackpy as tp
from PIL import Image
from scipy.spatial import cKDTree


def load(path):
    return np.asarray(Image.open(path)).astype(np.uint16)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--diameter", type=int, default=11)
    ap.add_argument("--separation", type=float, default=5.5)
    ap.add_argument("--minmass", type=float, default=0.0)
    ap.add_argument("--search-range", type=float, default=4.0)
    ap.add_argument("--sphere-diameter", type=float, default=9.5)
    ap.add_argument("--rounds", type=int, default=7)
    a = ap.parse_args()
    tp.quiet()
    paths = sorted(glob.glob(os.path.join(a.dir, "frame_*.png")))
    frames = [load(p) for p in paths]
    kw = dict(diameter=a.diameter, separation=a.separation, minmass=a.minmass,
              engine="numba", preprocess=True)
    # Warm-up: the numba JIT compiles on the first calls.
    for _ in range(2):
        tp.locate(frames[0], **kw)
    locate_s = link_s = float("inf")
    rounds = []
    cpu0 = time.process_time()
    for _ in range(a.rounds):
        found = []
        t0 = time.perf_counter()
        for t, f in enumerate(frames):
            df = tp.locate(f, **kw)
            df["frame"] = t
            found.append(df)
        rounds.append(time.perf_counter() - t0)
        locate_s = min(locate_s, rounds[-1] / len(frames))
        feats = pd.concat(found, ignore_index=True)
        t0 = time.perf_counter()
        tp.link(feats, a.search_range, memory=0)
        link_s = min(link_s, (time.perf_counter() - t0) / len(frames))
    cpu_s = (time.process_time() - cpu0) / (a.rounds * len(frames))

    truth = pd.read_csv(os.path.join(a.dir, "truth.csv"))
    h, w = frames[0].shape
    margin = a.diameter // 2 + 1
    n_in = hit = fp = 0
    se, nm = 0.0, 0
    for t in range(len(frames)):
        tr = truth[truth.frame == t][["x", "y"]].to_numpy()
        fe = feats[feats.frame == t][["x", "y"]].to_numpy()
        d, k = cKDTree(fe).query(tr, distance_upper_bound=a.sphere_diameter / 2)
        ok = np.isfinite(d)
        inside = ((tr >= margin + 1) & (tr <= np.array([w, h]) - 2 - margin)).all(axis=1)
        n_in += inside.sum()
        hit += (ok & inside).sum()
        used = np.zeros(len(fe), bool)
        used[k[ok]] = True
        fp += (~used).sum()
        se += (d[ok] ** 2).sum()
        nm += ok.sum()
    print(json.dumps({
        "trackpy": tp.__version__,
        "frames": len(frames),
        "rounds": a.rounds,
        "locate_ms": 1e3 * locate_s,
        "locate_median_ms": 1e3 * float(np.median(rounds)) / len(frames),
        "round_s": float(np.mean(rounds)),
        "link_ms": 1e3 * link_s,
        "cpu_ms": 1e3 * cpu_s,
        "recall": float(hit / n_in),
        "false_positives": int(fp),
        "rms_px": float(np.sqrt(se / nm)),
        "params": vars(a),
    }))


if __name__ == "__main__":
    main()
