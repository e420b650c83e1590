#!/usr/bin/env bash
# A real one-node Slurm cluster on this machine (as root): installs slurm-wlm and munge,
# starts munged, slurmctld and slurmd with a generated slurm.conf under a temp dir,
# submits a 4-shard study as a job array plus its dependent merge, waits for the merge,
# and compares the merged result with the single-process run, byte for byte. It stops
# every daemon it started, whatever happens.
#
#   scripts/slurm/test-local-cluster.sh [STUDY] [RT_RUNNER]
#
# Exit 0 only if the merged cases.csv and summary.json equal the unsharded ones.
set -euo pipefail
cd "$(dirname "$0")/../.."
STUDY="${1:-bench-configs/studies/mass-speed.toml}"
BIN="${2:-target/release/rt-runner}"
[[ -x "$BIN" ]] || cargo build --release -p rt-runner
BIN="$(realpath "$BIN")"
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    echo "slurm-test: installing slurm-wlm and munge"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q slurm-wlm munge >/dev/null
fi
WORK="$(mktemp -d -t halfcar-slurm-XXXXXX)"
HOST="$(hostname)"
PIDS=()
cleanup() {
    for f in "$WORK"/slurmd.pid "$WORK"/slurmctld.pid "$WORK"/munged.pid; do
        [[ -f "$f" ]] && kill "$(cat "$f")" 2>/dev/null || true
    done
    sleep 1
    for f in "$WORK"/slurmd.pid "$WORK"/slurmctld.pid "$WORK"/munged.pid; do
        [[ -f "$f" ]] && kill -9 "$(cat "$f")" 2>/dev/null || true
    done
    rm -rf "$WORK"
}
trap cleanup EXIT

# munge: a fresh key, and its own socket and pid file under WORK.
mkdir -p "$WORK/munge"
head -c 1024 /dev/urandom > "$WORK/munge/munge.key"
chown munge:munge "$WORK/munge/munge.key" "$WORK/munge" 2>/dev/null || true
chmod 400 "$WORK/munge/munge.key"
MUNGE_SOCKET="$WORK/munge/munge.socket"
munged --force --key-file="$WORK/munge/munge.key" --socket="$MUNGE_SOCKET" \
    --pid-file="$WORK/munged.pid" --log-file="$WORK/munged.log" --seed-file="$WORK/munge/seed"
export MUNGE_SOCKET

mkdir -p "$WORK/state" "$WORK/spool"
cat > "$WORK/slurm.conf" <<CONF
ClusterName=halfcar
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCKET
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
StateSaveLocation=$WORK/state
SlurmdSpoolDir=$WORK/spool
SlurmctldPidFile=$WORK/slurmctld.pid
SlurmdPidFile=$WORK/slurmd.pid
SlurmctldLogFile=$WORK/slurmctld.log
SlurmdLogFile=$WORK/slurmd.log
SlurmctldPort=16817
SlurmdPort=16818
ReturnToService=2
MpiDefault=none
NodeName=$HOST CPUs=$(nproc) State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES State=UP MaxTime=INFINITE
CONF
export SLURM_CONF="$WORK/slurm.conf"
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
    sinfo -h -o %t 2>/dev/null | grep -qE '^idle' && break
    sleep 0.5
done
sinfo -h -o "%n %t %c" || { echo "slurm-test: the node never came up"; tail -20 "$WORK"/*.log; exit 1; }

t0=$(date +%s.%N)
MERGE=$(scripts/slurm/submit-study.sh 4 "$STUDY" "$WORK/sharded" "$BIN")
echo "slurm-test: submitted 4 shards + merge job $MERGE"
for _ in $(seq 600); do
    state=$(sacct -n -X -j "$MERGE" -o State 2>/dev/null | head -1 | tr -d ' ' || true)
    [[ -z "$state" ]] && ! squeue -h -j "$MERGE" 2>/dev/null | grep -q . && [[ -f "$WORK/sharded/cases.csv" ]] && break
    [[ "$state" == COMPLETED ]] && break
    [[ "$state" =~ FAILED|CANCELLED|TIMEOUT ]] && { echo "slurm-test: merge $state"; cat "$WORK"/sharded/*.out; exit 1; }
    sleep 0.5
done
t1=$(date +%s.%N)
[[ -f "$WORK/sharded/cases.csv" ]] || { echo "slurm-test: no merged result"; ls -la "$WORK/sharded"; cat "$WORK"/sharded/*.out 2>/dev/null; tail -20 "$WORK"/slurm*.log; exit 1; }
"$BIN" study "$STUDY" --out "$WORK/whole" >/dev/null
for f in cases.csv summary.json; do
    cmp "$WORK/whole/$f" "$WORK/sharded/$f" || { echo "slurm-test: FAIL: $f differs"; exit 1; }
done
rows=$(($(wc -l < "$WORK/whole/cases.csv") - 1))
printf 'slurm-test: PASS: 4 Slurm array tasks + merge = the single-process run (%d cases, byte-identical), %.1f s from submit to merged\n' \
    "$rows" "$(echo "$t1 - $t0" | bc)"
