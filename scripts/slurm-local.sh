#!/usr/bin/env bash
# A single-node Slurm on this machine, for `a3 experiment run --executor slurm` and its
# test (`A3_SLURM=1 cargo test -p a3 --test experiment_cli`). As root.
#
#   bash scripts/slurm-local.sh start   # installs slurm-wlm + munge if missing, starts
#                                       # munged, slurmctld, slurmd; waits for the node
#   bash scripts/slurm-local.sh stop    # stops them by pid, removes the state folder
#
# State (slurm.conf, logs, pids, spool) lives in $A3_SLURM_DIR (default /tmp/a3-slurm);
# `start` prints the SLURM_CONF to export for the client commands. The configuration is
# the minimal one that starts Slurm 22.05 here (ARCHITECTURE.md / system.md):
# proctrack/linuxproc, task/none, select/cons_tres with CR_Core, ReturnToService=2.
set -euo pipefail
DIR=${A3_SLURM_DIR:-/tmp/a3-slurm}
CONF=$DIR/slurm.conf
HOST=$(hostname -s)

die() { echo "slurm-local: $*" >&2; exit 1; }

start() {
    [ "$(id -u)" = 0 ] || die "run as root (munged, slurmctld and slurmd need it)"
    if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
        echo "slurm-local: installing slurm-wlm munge" >&2
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge >/dev/null
    fi
    if [ -f "$DIR/slurmctld.pid" ] && kill -0 "$(cat "$DIR/slurmctld.pid")" 2>/dev/null; then
        echo "export SLURM_CONF=$CONF"
        echo "slurm-local: already running" >&2
        return 0
    fi
    mkdir -p "$DIR/state" "$DIR/spool" "$DIR/munge"
    # munge: a key (the packaged one, or a new one) and a socket in our folder.
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        if command -v mungekey >/dev/null; then mungekey -c -f -k /etc/munge/munge.key; else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none; fi
    fi
    chown -R munge:munge /etc/munge "$DIR/munge" 2>/dev/null || true
    chmod 400 /etc/munge/munge.key
    mkdir -p /run/munge /var/log/munge /var/lib/munge
    chown munge:munge /run/munge /var/log/munge /var/lib/munge
    if ! pgrep -u munge -x munged >/dev/null; then
        runuser -u munge -- munged --pid-file="$DIR/munge/munged.pid"
    fi
    CPUS=$(nproc)
    MEM=$(awk '/MemTotal/ {print int($2/1024*0.9)}' /proc/meminfo)
    cat > "$CONF" <<EOF
ClusterName=a3local
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$DIR/state
SlurmdSpoolDir=$DIR/spool
SlurmctldPidFile=$DIR/slurmctld.pid
SlurmdPidFile=$DIR/slurmd.pid
SlurmctldLogFile=$DIR/slurmctld.log
SlurmdLogFile=$DIR/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
NodeName=$HOST CPUs=$CPUS RealMemory=$MEM State=UNKNOWN
PartitionName=main Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
    slurmctld -f "$CONF"
    slurmd -f "$CONF"
    export SLURM_CONF=$CONF
    for _ in $(seq 1 60); do
        if sinfo -h -o %t 2>/dev/null | grep -q idle; then
            echo "export SLURM_CONF=$CONF"
            echo "slurm-local: node $HOST idle ($CPUS CPUs, $MEM MB); state in $DIR" >&2
            return 0
        fi
        sleep 0.5
    done
    die "the node did not come up idle in 30 s; see $DIR/slurmctld.log and $DIR/slurmd.log"
}

stop() {
    for d in slurmd slurmctld munge/munged; do
        f=$DIR/$d.pid
        if [ -f "$f" ]; then
            pid=$(cat "$f")
            kill "$pid" 2>/dev/null || true
            for _ in $(seq 1 20); do kill -0 "$pid" 2>/dev/null || break; sleep 0.25; done
            kill -9 "$pid" 2>/dev/null || true
        fi
    done
    rm -rf "$DIR"
    echo "slurm-local: stopped" >&2
}

case "${1:-}" in
    start) start ;;
    stop) stop ;;
    *) die "usage: $0 start|stop" ;;
esac
