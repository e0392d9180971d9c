#!/usr/bin/env bash
# Side-by-side benchmark of the MD engine (`kovacsd md`) against LAMMPS on the vibrated layer of
# Appendix B of the paper: same N, box side L, Gamma, dt = t_c/50 and contact law on both sides.
#
# It prints one table: atom-steps per second of each engine (N = 1000 and 10000, 1 and 2 cores),
# the restitution of a head-on pair and sphere-wall collision against the analytic values, and
# the steady horizontal temperature at Gamma = 12.5 with block standard errors.
#
#   scripts/bench_md_vs_lammps.sh            # everything (5-8 minutes on 2 cores after the build)
#   LAMMPS_ONLY=1 scripts/bench_md_vs_lammps.sh
#
# Knobs (environment): BENCH_OUT (results folder), BENCH_SECONDS (target loop time of each
# speed run, default 6), BENCH_REPEATS (measured runs per engine and size, the fastest kept,
# default 3), STEADY_CYCLES (averaged drive cycles, default 20000), TRANSIENT_CYCLES
# (discarded first, default 200). LAMMPS comes from Debian's `lammps` package (installed here
# when missing); its 2-core runs use MPI (`mpirun -np 2`), as that build has no OPENMP package.
set -euo pipefail
cd "$(dirname "$0")/.."

OUT=${BENCH_OUT:-target/bench-md-vs-lammps}
SECONDS_TARGET=${BENCH_SECONDS:-6}
STEADY_CYCLES=${STEADY_CYCLES:-20000}
TRANSIENT_CYCLES=${TRANSIENT_CYCLES:-200}
REPEATS=${BENCH_REPEATS:-3}
GAMMA=12.5
NS=(1000 10000)
CORES=(1 2)
TOOLS=scripts/lammps/lmp_tools.py
DECKS=scripts/lammps
mkdir -p "$OUT"

# --- LAMMPS -------------------------------------------------------------------------------
find_lmp() {
  for b in lmp lmp_stable lmp_serial lmp_mpi; do
    if command -v "$b" >/dev/null; then echo "$b"; return 0; fi
  done
  return 1
}
if ! LMP=$(find_lmp); then
  if command -v apt-get >/dev/null; then
    echo "installing LAMMPS (Debian package lammps)" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq lammps >/dev/null
  fi
  LMP=$(find_lmp) || { echo "no LAMMPS binary (lmp) found" >&2; exit 1; }
fi
LMP_HELP=$("$LMP" -h 2>&1 || true)
for style in GRANULAR "gran/hooke " "wall/gran " "nve/sphere "; do
  if ! grep -q -- "$style" <<<"$LMP_HELP"; then
    echo "$LMP lacks $style (needs the GRANULAR package)" >&2
    exit 1
  fi
done
LMP_VERSION=$(grep -m1 -o 'Large-scale Atomic/Molecular Massively Parallel Simulator - .*' <<<"$LMP_HELP" \
  | sed 's/.*Simulator - //' || true)
if [ "$(id -u)" = 0 ]; then
  export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
fi
lmp_run() { # cores, then lmp arguments
  local cores=$1; shift
  if [ "$cores" = 1 ]; then
    "$LMP" -screen none "$@"
  else
    mpirun -np "$cores" "$LMP" -screen none "$@"
  fi
}

# --- kovacsd ------------------------------------------------------------------------------
KOVACSD=./target/release/kovacsd
HAVE_MD=0
if [ -z "${LAMMPS_ONLY:-}" ]; then
  cargo build --release -p kovacsd 2>&1 | tail -3
  if "$KOVACSD" md --help >/dev/null 2>&1; then
    HAVE_MD=1
  else
    echo "WARNING: '$KOVACSD md' is not available: only the LAMMPS side will run" >&2
  fi
fi

# --- machine --------------------------------------------------------------------------------
echo "== machine"
echo "date (UTC): $(date -u '+%Y-%m-%d %H:%M')"
echo "nproc: $(nproc)"
lscpu | grep 'Model name' || true
echo "load: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "LAMMPS: $LMP ($LMP_VERSION), $(mpirun --version 2>/dev/null | head -1 || echo 'no mpirun')"
python3 "$TOOLS" params
echo

# Steps for a run of about SECONDS_TARGET seconds, from a short calibration rate.
steps_for() { # n, atom-steps per second
  python3 -c "import math,sys; n,r,t=int(sys.argv[1]),float(sys.argv[2]),float(sys.argv[3]); \
print(max(1000, int(math.ceil(t*r/n/1000.0))*1000))" "$1" "$2" "$SECONDS_TARGET"
}
json_field() { python3 -c "import json,sys; print(json.loads(open(sys.argv[1]).read().strip().splitlines()[-1])[sys.argv[2]])" "$1" "$2"; }

# --- speed ------------------------------------------------------------------------------
# Each measurement: a short calibration run sets the step count for about SECONDS_TARGET s of
# loop time; a run that still comes out under 5/6 of it (5 s by default) is redone longer.
# Warm-ups: 100 drive cycles (11055 steps) before a measured run, as `kovacsd md bench` does by
# default, so that both time the layer after its initial collapse onto the plate; 10 cycles
# before a calibration run.
lammps_bench() { # n cores steps warmup-cycles -> $OUT/lammps_bench_n{n}_p{cores}.json
  local n=$1 k=$2 steps=$3 base="$OUT/lammps_bench_n$1_p$2"
  lmp_run "$k" -in "$DECKS/layer.in" -var dir "$DECKS" -var data "$OUT/scene_n$n.data" \
    -var Gamma "$GAMMA" -var mode bench -var warmup $(($4 * 11055 / 100)) -var steps "$steps" \
    -log "$base.log"
  python3 "$TOOLS" loop "$base.log" \
    --extra "{\"engine\": \"lammps\", \"parallel\": \"$([ "$k" = 1 ] && echo serial || echo "mpirun -np $k")\"}" \
    >"$base.json"
}
kovacsd_bench() { # n threads steps warmup-cycles -> $OUT/kovacsd_bench_n{n}_t{threads}.json
  local n=$1 k=$2 steps=$3
  "$KOVACSD" md bench --n "$n" --gamma "$GAMMA" --steps "$steps" --threads "$k" \
    --warmup-cycles "$4" --json >"$OUT/kovacsd_bench_n$1_t$2.json"
}
measure() { # lammps|kovacsd n cores calibration-steps
  local engine=$1 n=$2 k=$3 cal=$4 file rate steps secs
  if [ "$engine" = lammps ]; then file="$OUT/lammps_bench_n${n}_p$k.json"; else file="$OUT/kovacsd_bench_n${n}_t$k.json"; fi
  "${engine}_bench" "$n" "$k" "$cal" 10
  rate=$(json_field "$file" atom_steps_per_second)
  for _ in 1 2; do
    steps=$(steps_for "$n" "$rate")
    "${engine}_bench" "$n" "$k" "$steps" 100
    secs=$(json_field "$file" seconds)
    rate=$(json_field "$file" atom_steps_per_second)
    python3 -c "import sys; sys.exit(0 if float(sys.argv[1]) >= float(sys.argv[2]) * 5 / 6 else 1)" \
      "$secs" "$SECONDS_TARGET" && break
  done
  # Best of REPEATS runs of that length: on a shared machine the slow runs are the ones a
  # neighbour slowed, for either engine alike.
  cp "$file" "$file.best"
  for _ in $(seq 2 "$REPEATS"); do
    "${engine}_bench" "$n" "$k" "$steps" 100
    if python3 -c "import sys; sys.exit(0 if float(sys.argv[1]) > float(sys.argv[2]) else 1)" \
      "$(json_field "$file" atom_steps_per_second)" "$(json_field "$file.best" atom_steps_per_second)"; then
      cp "$file" "$file.best"
    fi
  done
  mv "$file.best" "$file"
  printf '%-8s N=%-6s cores=%s: %s\n' "$engine" "$n" "$k" "$(tail -1 "$file")"
}

echo "== speed"
for n in "${NS[@]}"; do
  python3 "$TOOLS" scene "$n" "$OUT/scene_n$n.data"
  for k in "${CORES[@]}"; do
    measure lammps "$n" "$k" $((20000000 / n))
    if [ "$HAVE_MD" = 1 ]; then measure kovacsd "$n" "$k" $((5000000 / n)); fi
  done
done
echo

# --- collisions -----------------------------------------------------------------------------
echo "== collisions"
# 128 contact phases within a step, as kovacsd md collide averages over by default.
for kind in pair wall; do
  "$LMP" -screen none -in "$DECKS/collide.in" -var dir "$DECKS" -var kind "$kind" -var phases 128 \
    -log "$OUT/lammps_collide_$kind.log"
  python3 "$TOOLS" collide "$OUT/lammps_collide_$kind.log" "$kind" >"$OUT/lammps_collide_$kind.json"
  echo "LAMMPS   $kind: $(cat "$OUT/lammps_collide_$kind.json")"
done
if [ "$HAVE_MD" = 1 ]; then
  "$KOVACSD" md collide --phases 128 --json >"$OUT/kovacsd_collide_pair.json"
  "$KOVACSD" md collide --wall --phases 128 --json >"$OUT/kovacsd_collide_wall.json"
  echo "kovacsd  pair: $(tail -1 "$OUT/kovacsd_collide_pair.json")"
  echo "kovacsd  wall: $(tail -1 "$OUT/kovacsd_collide_wall.json")"
fi
echo

# --- steady temperature ---------------------------------------------------------------------
echo "== steady state, Gamma = $GAMMA, N = 1000"
# fix ave/time rows span 1105 steps, about 10 drive cycles of 110.55 steps.
period_steps=$(python3 -c "import json,sys; p=json.loads(sys.argv[1]); print(p['period']/p['dt'])" \
  "$(python3 "$TOOLS" params)")
rows=$(python3 -c "import math,sys; print(max(16, math.ceil(float(sys.argv[1])*float(sys.argv[2])/1105/16)*16))" \
  "$STEADY_CYCLES" "$period_steps")
# The transient is a whole number of rows, so that fix ave/time writes exactly $rows rows.
transient=$(python3 -c "import math,sys; print(math.ceil(float(sys.argv[1])*float(sys.argv[2])/1105)*1105)" \
  "$TRANSIENT_CYCLES" "$period_steps")
steps=$((rows * 1105))
cycles=$(python3 -c "import sys; print(round(int(sys.argv[1])/float(sys.argv[2])))" "$steps" "$period_steps")
rm -f "$OUT/lammps_T.dat"
# The two steady runs are not timed: they run side by side, one core each.
if [ "$HAVE_MD" = 1 ]; then
  "$KOVACSD" md steady --gamma "$GAMMA" --cycles $((cycles + TRANSIENT_CYCLES)) --json \
    >"$OUT/kovacsd_steady.json" &
  md_pid=$!
fi
lmp_run 1 -in "$DECKS/layer.in" -var dir "$DECKS" -var data "$OUT/scene_n1000.data" -var Gamma "$GAMMA" \
  -var mode steady -var transient "$transient" -var steps "$steps" -var tfile "$OUT/lammps_T.dat" \
  -log "$OUT/lammps_steady.log"
python3 "$TOOLS" steady "$OUT/lammps_T.dat" \
  --extra "{\"n\": 1000, \"gamma\": $GAMMA, \"cycles\": $cycles, \"discarded_cycles\": $TRANSIENT_CYCLES}" \
  >"$OUT/lammps_steady.json"
echo "LAMMPS   $(cat "$OUT/lammps_steady.json")"
if [ "$HAVE_MD" = 1 ]; then
  wait "$md_pid"
  echo "kovacsd  $(tail -1 "$OUT/kovacsd_steady.json")"
fi
echo

echo "== table"
python3 "$TOOLS" table "$OUT" --ns "${NS[@]}" --threads "${CORES[@]}" | tee "$OUT/table.md"
