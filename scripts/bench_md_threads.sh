#!/usr/bin/env bash
# One layer on 1 and 2 threads, alternated, best of ROUNDS runs each (the second core of a VM is
# often shared with its host, so single runs scatter): the scaling figures of BENCHMARKS.md.
#
#   scripts/bench_md_threads.sh [N [STEPS [ROUNDS]]]     # default 10000 20000 5
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-10000}
STEPS=${2:-20000}
ROUNDS=${3:-5}
cargo build --release -p kovacsd --bin kovacsd 2>&1 | tail -1 >&2
for _ in $(seq "$ROUNDS"); do
  for k in 1 2; do
    ./target/release/kovacsd md bench --n "$N" --steps "$STEPS" --threads "$k" \
      --warmup-cycles 10 -q --json | tail -1
  done
done | python3 -c '
import json, sys
runs = {}
for line in sys.stdin:
    d = json.loads(line)
    runs.setdefault(d["threads"], []).append(d["atom_steps_per_second"])
best = {k: max(v) for k, v in runs.items()}
print(f"N = {'"$N"'}: best of {len(runs[1])}: 1 thread {best[1]:.3g}, 2 threads {best[2]:.3g} "
      f"atom-steps/s, ratio {best[2] / best[1]:.2f}")
for k, v in sorted(runs.items()):
    print(f"  {k} thread(s): " + " ".join(f"{x:.3g}" for x in v))
'
