#!/usr/bin/env bash
# Tracking against trackpy on the same lab-like frames: ours (cargo bench, 1 and 2
# threads) and trackpy.locate (numba engine, preprocess on) + trackpy.link, per frame after
# warm-up, each with its accuracy against the renderer's truth. Both sides take their
# least time over seven rounds (locate and link apart), and the rounds are of one length:
# a round of trackpy's locates the ten frames once (1.2 to 1.5 s here); ours locates them
# again and again for as long. Rounds of one pass of the frames (a tenth of a second for
# ours) would sample the machine's speed, which drifts by a third over seconds, over a
# span a twentieth of trackpy's: the first run of ours below, which writes the frames,
# does that, and its figures are printed for comparison. Prints a table.
#
#   scripts/bench_tracking_vs_trackpy.sh [FRAMES_DIR]
#
# trackpy and numba come from PyPI into a throwaway venv (/tmp/trackpy-venv).
set -euo pipefail
cd "$(dirname "$0")/.."
dir=${1:-/tmp/kovacs-tracking-frames}
venv=/tmp/trackpy-venv
mkdir -p "$dir"
if ! "$venv/bin/python" -c 'import trackpy, numba, PIL, scipy' 2>/dev/null; then
    python3 -m venv "$venv"
    "$venv/bin/pip" install -q trackpy numba pillow scipy
fi
echo "machine: nproc $(nproc), $(lscpu | grep 'Model name' | sed 's/  */ /g'), load $(cut -d' ' -f1-3 /proc/loadavg)"
KOVACS_TRACKING_FRAMES_DIR="$dir" cargo bench -q -p kovacs-tracking --bench tracking | tee "$dir/ours-short.txt"
"$venv/bin/python" scripts/trackpy_bench.py "$dir" --diameter 11 --separation 5.5 \
    --minmass 0 --search-range 4 | tee "$dir/trackpy.json"
round_s=$("$venv/bin/python" -c 'import json,sys; print(json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])["round_s"])' "$dir/trackpy.json")
KOVACS_TRACKING_ROUND_SECONDS="$round_s" cargo bench -q -p kovacs-tracking --bench tracking | tee "$dir/ours.txt"
"$venv/bin/python" - "$dir" <<'PY'
import json, re, sys
d = sys.argv[1]
def results(path):
    out = {}
    for line in open(path):
        if line.startswith("RESULT"):
            kv = dict(x.split("=") for x in line.split()[1:])
            out[int(kv["threads"])] = kv
    return out
ours = results(f"{d}/ours.txt")
short = results(f"{d}/ours-short.txt")
tp = json.loads(open(f"{d}/trackpy.json").read().strip().splitlines()[-1])
rows = [
    ("ours, 1 thread", float(ours[1]["locate_ms"]), float(ours[1]["link_ms"]),
     float(ours[1]["cpu_ms"]), ours[1]["recall"], ours[1]["fp"], ours[1]["rms"]),
    ("ours, 2 threads", float(ours[2]["locate_ms"]), float(ours[2]["link_ms"]),
     float(ours[2]["cpu_ms"]), ours[2]["recall"], ours[2]["fp"], ours[2]["rms"]),
    (f"trackpy {tp['trackpy']} (numba)", tp["locate_ms"], tp["link_ms"], tp["cpu_ms"],
     f"{tp['recall']:.5f}", tp["false_positives"], f"{tp['rms_px']:.4f}"),
]
t1 = rows[0][1] + rows[0][2]
print()
print("| pipeline | locate ms/frame | link ms/frame | total ms/frame | trackpy / this (wall) | CPU ms/frame | recall | false positives | rms error px |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
ttp = rows[2][1] + rows[2][2]
for name, lo, li, cpu, rec, fp, rms in rows:
    tot = lo + li
    print(f"| {name} | {lo:.2f} | {li:.2f} | {tot:.2f} | {ttp / tot:.1f}x | {cpu:.2f} | {rec} | {fp} | {rms} |")
print()
print(f"Rounds of {tp['round_s']:.2f} s. Medians of the rounds, locate + least link, ms/frame:")
med_tp = tp["locate_median_ms"] + tp["link_ms"]
for t in (1, 2):
    med = float(ours[t]["locate_median_ms"]) + float(ours[t]["link_ms"])
    print(f"  ours, {t} thread(s): {med:.2f} ({med_tp / med:.1f}x); trackpy {med_tp:.1f}")
for t in (1, 2):
    s = float(short[t]["locate_ms"]) + float(short[t]["link_ms"])
    print(f"  ours, {t} thread(s), rounds of one pass of the frames: least {s:.2f} ({ttp / s:.1f}x)")
PY
