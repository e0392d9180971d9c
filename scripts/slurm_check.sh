#!/bin/bash
# Proves the Slurm scale-out on a real one-node Slurm (Debian's slurm-wlm): installs Slurm and
# MUNGE when missing (apt-get, as root), starts munged, slurmctld and slurmd for localhost,
# submits deploy/slurm/submit.sh on deploy/slurm/smoke.toml (8 realizations in 4 slices) on
# the kinetic scene (kinetic-tracked.toml), runs the same protocol on one machine with `kovacsd run`, and compares the
# two results.json, ignoring run ids and paths. Exits non-zero on any difference.
# Not part of the test suite (installs packages, starts daemons); its output is in docs/SLURM.md.
# Usage: scripts/slurm_check.sh [WORKDIR]   (KOVACSD=path to use a built binary)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
work=$(realpath -m "${1:-/tmp/kovacs-slurm-check}")
conf_dir=/tmp/kovacs-slurm
protocol=$root/deploy/slurm/smoke.toml
# The kinetic scene with tracking noise: realizations differ frame by frame, so equality
# checks seeds and order, not identical series.
scene=$root/sim-backend/scenes/kinetic-tracked.toml
host=$(hostname -s)

if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    echo "== installing slurm-wlm and munge"
    apt-get update -q && DEBIAN_FRONTEND=noninteractive apt-get install -y -q \
        --no-install-recommends slurm-wlm munge
fi
if [ -z "${KOVACSD:-}" ]; then
    (cd "$root" && cargo build -q -p kovacsd --bin kovacsd)
    KOVACSD=$root/target/debug/kovacsd
fi
export KOVACSD
export RUST_LOG=${RUST_LOG:-warn}

echo "== slurm.conf for $host"
rm -rf "$conf_dir" "$work"
mkdir -p "$conf_dir/state" "$conf_dir/spool" "$work"
cat > "$conf_dir/slurm.conf" <<CONF
ClusterName=kovacs-check
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$conf_dir/state
SlurmdSpoolDir=$conf_dir/spool
SlurmctldPidFile=$conf_dir/slurmctld.pid
SlurmdPidFile=$conf_dir/slurmd.pid
SlurmctldLogFile=/tmp/slurmctld.log
SlurmdLogFile=/tmp/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
SwitchType=switch/none
ReturnToService=2
NodeName=$host CPUs=2 State=UNKNOWN
PartitionName=check Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$conf_dir/slurm.conf

started=()
stop_all() {
    # Only the daemons this script started, by their pid files.
    for pidfile in "${started[@]}"; do
        [ -f "$pidfile" ] && kill "$(cat "$pidfile")" 2>/dev/null || true
    done
}
trap stop_all EXIT

echo "== munge"
if [ ! -s /etc/munge/munge.key ]; then
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
fi
chown munge:munge /etc/munge/munge.key && chmod 0400 /etc/munge/munge.key
mkdir -p /run/munge /var/log/munge /var/lib/munge
chown munge:munge /run/munge /var/log/munge /var/lib/munge
if ! munge -n >/dev/null 2>&1; then
    runuser -u munge -- /usr/sbin/munged --pid-file=/run/munge/kovacs-check.pid \
        --log-file=/tmp/munged.log
    started+=(/run/munge/kovacs-check.pid)
fi
munge -n | unmunge >/dev/null

echo "== slurmctld and slurmd"
/usr/sbin/slurmctld -f "$SLURM_CONF"
started+=("$conf_dir/slurmctld.pid")
sleep 1
/usr/sbin/slurmd -f "$SLURM_CONF"
started+=("$conf_dir/slurmd.pid")
for _ in $(seq 60); do
    state=$(sinfo -h -N -o %t 2>/dev/null | head -1 || true)
    [ "$state" = idle ] && break
    sleep 1
done
sinfo
[ "$state" = idle ] || { echo "node not idle ($state); see /tmp/slurm*.log" >&2; exit 1; }

echo "== split run through Slurm: 4 slices of 8 realizations"
final=$("$root/deploy/slurm/submit.sh" "$protocol" "$work/split" 4 "$scene")
for _ in $(seq 600); do
    [ -z "$(squeue -h -o %i)" ] && break
    sleep 1
done
squeue
echo "-- job outputs"
for f in "$work"/split/logs/*.out; do echo "# $(basename "$f")"; cat "$f"; done
[ -f "$work/split/results/results.json" ] || { echo "no merged results (final job $final)" >&2; exit 1; }

echo "== the same protocol on one machine"
"$KOVACSD" run --protocol "$protocol" --scene "$scene" --out "$work/single" 2>/dev/null

echo "== comparison"
python3 - "$work/single/results.json" "$work/split/results/results.json" <<'PY'
import json, sys
def load(path):
    d = json.load(open(path))
    for k in ("run_id", "mcap"):  # run ids and paths; results.json holds no timings
        d.pop(k)
    return d
a, b = load(sys.argv[1]), load(sys.argv[2])
def diff(x, y, at="$"):
    if type(x) is not type(y):
        return [f"{at}: {x!r} vs {y!r}"]
    if isinstance(x, dict):
        out = [f"{at}.{k}: only in one" for k in set(x) ^ set(y)]
        for k in sorted(set(x) & set(y)):
            out += diff(x[k], y[k], f"{at}.{k}")
        return out
    if isinstance(x, list):
        if len(x) != len(y):
            return [f"{at}: lengths {len(x)} vs {len(y)}"]
        return [d for i, (u, v) in enumerate(zip(x, y)) for d in diff(u, v, f"{at}[{i}]")]
    return [] if repr(x) == repr(y) else [f"{at}: {x!r} vs {y!r}"]
d = diff(a, b)
numbers = sum(1 for _ in json.dumps(a).split(","))
print(f"compared single vs merged: {len(d)} differences over ~{numbers} values")
for line in d[:20]:
    print("  ", line)
sys.exit(1 if d else 0)
PY
echo "== identical"
