#!/usr/bin/env bash
# Tracking against trackpy on the same lab-like frames: ours (cargo bench, 1 and 2
# threads) and trackpy.locate (numba engine, preprocess on) + trackpy.link, per frame after
# warm-up, each with its accuracy against the renderer's truth. Both sides take their
# least time over seven rounds of the ten frames (locate and link apart). Prints a table.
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
KOVACS_TRACKING_FRAMES_DIR="$dir" cargo bench -q -p kovacs-daemon --bench tracking | tee "$dir/ours.txt"
"$venv/bin/python" scripts/trackpy_bench.py "$dir" --diameter 11 --separation 5.5 \
    --minmass 0 --search-range 4 | tee "$dir/trackpy.json"
"$venv/bin/python" - "$dir" <<'PY'
import json, re, sys
d = sys.argv[1]
ours = {}
for line in open(f"{d}/ours.txt"):
    if line.startswith("RESULT"):
        kv = dict(x.split("=") for x in line.split()[1:])
        ours[int(kv["threads"])] = kv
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
PY
