#!/usr/bin/env bash
# End-to-end check of `mbns sweep --emit-slurm` on a real (single-node) SLURM cluster.
#
# Installs slurm-wlm and munge from Debian's packages, starts munged, slurmctld and slurmd on this
# machine, submits the script that `mbns sweep experiments/sweep_small.toml --emit-slurm 3` writes
# (3 array tasks), waits for it, runs `mbns report`, and checks that results.csv is byte-identical
# to an unsharded local sweep. Stops the daemons it started. Needs root (run by .ci/run).
#
#   bash tools/slurm_test.sh            # uses target/release/mbns, building it if missing
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)

if [ "$(id -u)" != 0 ]; then
    echo "slurm_test: needs root (it installs packages and starts daemons)" >&2
    exit 2
fi

echo "== slurm_test: packages"
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq
    apt-get install -y -qq slurm-wlm munge >/dev/null
fi

echo "== slurm_test: mbns binary"
[ -x target/release/mbns ] || cargo build --release --quiet
MBNS="$ROOT/target/release/mbns"

WORK=$(mktemp -d /tmp/mbns-slurm.XXXXXX)
CONF="$WORK/etc"
chmod 0755 "$WORK"
mkdir -p "$CONF" "$WORK/spool/ctld" "$WORK/spool/d" "$WORK/run" "$WORK/log" "$WORK/munge"
STARTED_PIDS=()

cleanup() {
    set +e
    if [ -n "${SLURM_CONF:-}" ]; then
        scontrol shutdown >/dev/null 2>&1
        sleep 1
    fi
    for p in "${STARTED_PIDS[@]}"; do
        kill "$p" >/dev/null 2>&1
    done
    [ -n "${MUNGE_PID:-}" ] && kill "$MUNGE_PID" >/dev/null 2>&1
    sleep 1
    rm -rf "$WORK"
}
trap cleanup EXIT

echo "== slurm_test: munged"
MUNGE_SOCK="$WORK/munge/munge.socket"
if [ ! -s /etc/munge/munge.key ]; then
    mkdir -p /etc/munge
    dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key status=none
fi
chown munge:munge /etc/munge/munge.key 2>/dev/null || true
chmod 0400 /etc/munge/munge.key
mkdir -p /var/lib/munge /var/log/munge /run/munge
chown munge:munge /var/lib/munge /var/log/munge /run/munge "$WORK/munge"
# A socket of our own, so a munged already running on this machine is left alone.
runuser -u munge -- /usr/sbin/munged --socket="$MUNGE_SOCK" \
    --pid-file="$WORK/munge/munged.pid" --log-file="$WORK/munge/munged.log" --seed-file="$WORK/munge/munge.seed"
for _ in $(seq 50); do [ -s "$WORK/munge/munged.pid" ] && break; sleep 0.1; done
MUNGE_PID=$(cat "$WORK/munge/munged.pid")

echo "== slurm_test: slurm.conf"
NODE=$(hostname -s)
CPUS=$(nproc)
MEM=$(awk '/MemTotal/ {print int($2 / 1024 * 0.9)}' /proc/meminfo)
cat >"$CONF/slurm.conf" <<EOF
ClusterName=mbnstest
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=16817
SlurmdPort=16818
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$MUNGE_SOCK
CredType=cred/munge
StateSaveLocation=$WORK/spool/ctld
SlurmdSpoolDir=$WORK/spool/d
SlurmctldPidFile=$WORK/run/slurmctld.pid
SlurmdPidFile=$WORK/run/slurmd.pid
SlurmctldLogFile=$WORK/log/slurmctld.log
SlurmdLogFile=$WORK/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SchedulerType=sched/backfill
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=mbns Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF="$CONF/slurm.conf"

echo "== slurm_test: slurmctld, slurmd"
/usr/sbin/slurmctld -D -i >"$WORK/log/slurmctld.out" 2>&1 &
STARTED_PIDS+=($!)
/usr/sbin/slurmd -D -N "$NODE" >"$WORK/log/slurmd.out" 2>&1 &
STARTED_PIDS+=($!)
ready=0
for _ in $(seq 120); do
    if sinfo -h -N -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then ready=1; break; fi
    sleep 0.5
done
if [ "$ready" != 1 ]; then
    echo "slurm_test: the node never became idle" >&2
    sinfo -N -l >&2 || true
    tail -n 30 "$WORK"/log/*.log "$WORK"/log/*.out >&2 || true
    exit 1
fi
sinfo -N

echo "== slurm_test: emitted script, 3 array tasks"
"$MBNS" sweep experiments/sweep_small.toml --out "$WORK/slurm" --emit-slurm 3
# Submitted from another folder with an empty PATH addition: the script must name its binary.
( cd "$WORK" && sbatch --wait "$WORK/slurm/sweep.sbatch" )
for f in "$WORK"/slurm/slurm-*.out; do
    if grep -qiE 'error|panicked' "$f"; then
        echo "slurm_test: $f reports an error:" >&2
        cat "$f" >&2
        exit 1
    fi
done
ls "$WORK"/slurm/slurm-*.out | wc -l | xargs echo "task logs:"
"$MBNS" report "$WORK/slurm" --quiet

echo "== slurm_test: unsharded local sweep"
"$MBNS" sweep experiments/sweep_small.toml --out "$WORK/local" --quiet
"$MBNS" report "$WORK/local" --quiet

if cmp "$WORK/slurm/results.csv" "$WORK/local/results.csv"; then
    echo "slurm_test: results.csv byte-identical ($(wc -l <"$WORK/local/results.csv") lines)"
else
    echo "slurm_test: results.csv differs between SLURM and local" >&2
    diff "$WORK/slurm/results.csv" "$WORK/local/results.csv" | head -20 >&2
    exit 1
fi
