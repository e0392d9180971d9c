#!/usr/bin/env bash
# Two variants of the MD step, alternated, best and median of ROUNDS runs each: how the
# per-core figures of docs/MD.md ("Performance notes") compare two builds or two settings on a
# host whose speed drifts by more than the effects measured.
#
#   scripts/bench_md_ab.sh N STEPS ROUNDS "BIN_A [FLAGS]" "BIN_B [FLAGS]" ["FLAGS FOR BOTH"]
#   scripts/bench_md_ab.sh 1000 100000 16 \
#       "target/release/kovacsd --baseline-vectors" "target/release/kovacsd"
#
# FLAGS are `kovacsd md bench` options (--threads, --skin, --gamma, --storage, ...).
set -euo pipefail
[ $# -ge 5 ] || { sed -n '2,9p' "$0" >&2; exit 2; }
N=$1; STEPS=$2; ROUNDS=$3; A=$4; B=$5; BOTH=${6:-}
for x in "$N" "$STEPS" "$ROUNDS"; do
  [[ "$x" =~ ^[1-9][0-9]*$ ]] || { echo "N, STEPS and ROUNDS must be positive integers, got '$x'" >&2; exit 2; }
done
for _ in $(seq "$ROUNDS"); do
  for w in A B; do
    if [ "$w" = A ]; then read -ra c <<<"$A"; else read -ra c <<<"$B"; fi
    read -ra both <<<"$BOTH"
    rate=$("${c[0]}" md bench --n "$N" --steps "$STEPS" -q --json "${c[@]:1}" "${both[@]}" \
      | tail -1 | python3 -c 'import json, sys; print(json.load(sys.stdin)["atom_steps_per_second"])')
    echo "$w $rate"
  done
done | python3 -c '
import statistics as st, sys
runs = {}
for line in sys.stdin:
    w, v = line.split()
    runs.setdefault(w, []).append(float(v))
for w in ("A", "B"):
    print(f"{w}: best {max(runs[w]):.3e}, median {st.median(runs[w]):.3e} atom-steps/s over {len(runs[w])}")
a, b = runs["A"], runs["B"]
print(f"B / A: best {max(b) / max(a):.3f}, median {st.median(b) / st.median(a):.3f}")
'
