#!/usr/bin/env bash
# Two builds of the tracking bench compared in paired runs: both binaries run at once,
# one pinned to each core, the cores swapped between pairs, so both see the same phase
# of a shared machine whose speed drifts by a third over seconds (the cores drift apart
# less). Prints each run's one-thread total and stages, ms/frame.
#
#   cargo bench -p kovacs-tracking --bench tracking --no-run   # at each of the two commits,
#   cp target/release/deps/tracking-<hash> /tmp/old          # copying the binary it names
#   scripts/ab_tracking_bench.sh /tmp/old /tmp/new [PAIRS]   # PAIRS: 4 by default
#
# Compare stages by their ratio in each pair, normalised by a stage neither build changed.
set -euo pipefail
a=$1 b=$2 pairs=${3:-4}
out=$(mktemp -d)
stages() {
    grep -A1 '^threads 1' "$1" | tr '\n' ' ' | sed -E 's/.*total ([0-9.]+) ms.*band-pass and peaks ([0-9.]+), integer centroids ([0-9.]+), neighbours and profile ([0-9.]+), sweeps \[([0-9., ]+)\].*/total \1, band-pass \2, integer centroids \3, neighbours \4, sweeps \5/'
}
for i in $(seq "$pairs"); do
    if [ $((i % 2)) = 1 ]; then ca=0 cb=1; else ca=1 cb=0; fi
    taskset -c $ca "$a" > "$out/a" 2>&1 &
    taskset -c $cb "$b" > "$out/b" 2>&1 &
    wait
    echo "pair $i  A (core $ca): $(stages "$out/a")"
    echo "pair $i  B (core $cb): $(stages "$out/b")"
done
rm -r "$out"
