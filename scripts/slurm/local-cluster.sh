#!/usr/bin/env bash
# A one-machine Slurm cluster for trying `library build --slurm`: munge for
# authentication, slurmctld and slurmd on localhost, one partition holding
# this machine. Debian or Ubuntu, as root (slurmd runs jobs as their user).
#
#   scripts/slurm/local-cluster.sh start    install what is missing, start
#   scripts/slurm/local-cluster.sh status   sinfo and the queue
#   scripts/slurm/local-cluster.sh stop     stop slurmd, slurmctld, munged
#
# Everything the cluster writes (slurm.conf, state, logs) is under
# $WRENCHPILOT_SLURM_DIR (default /tmp/wrenchpilot-slurm); /etc is touched only
# for munge's key, which is created if the machine has none. Clients find the
# cluster through SLURM_CONF: `start` prints the line to export.
set -euo pipefail
state=${WRENCHPILOT_SLURM_DIR:-/tmp/wrenchpilot-slurm}
conf=$state/slurm.conf
export SLURM_CONF=$conf

need_root() {
    if [ "$(id -u)" != 0 ]; then
        echo "local-cluster.sh: run as root (slurmd must be able to run jobs as their user)" >&2
        exit 1
    fi
}

install_packages() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sbatch >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || missing+=(munge)
    if [ ${#missing[@]} -gt 0 ]; then
        echo "installing ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
    fi
}

start_munge() {
    if munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1; then
        return
    fi
    if [ ! -s /etc/munge/munge.key ]; then
        mkdir -p /etc/munge
        dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
    fi
    chown munge:munge /etc/munge/munge.key
    chmod 400 /etc/munge/munge.key
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown munge:munge /run/munge /var/lib/munge /var/log/munge
    runuser -u munge -- /usr/sbin/munged
    for _ in $(seq 50); do
        munge -n </dev/null 2>/dev/null | unmunge >/dev/null 2>&1 && return
        sleep 0.1
    done
    echo "local-cluster.sh: munged did not come up" >&2
    exit 1
}

write_conf() {
    local host node
    host=$(hostname -s)
    # slurmd's own view of this machine (CPUs, sockets, cores, memory).
    node=$(slurmd -C | head -n 1)
    mkdir -p "$state"/{ctld,spool,log}
    cat >"$conf" <<CONF
# Written by scripts/slurm/local-cluster.sh: one node, no accounting, no cgroups.
ClusterName=wrenchpilot-local
SlurmctldHost=${host}(127.0.0.1)
SlurmUser=root
AuthType=auth/munge
CredType=cred/munge
StateSaveLocation=${state}/ctld
SlurmdSpoolDir=${state}/spool
SlurmctldPidFile=${state}/slurmctld.pid
SlurmdPidFile=${state}/slurmd.pid
SlurmctldLogFile=${state}/log/slurmctld.log
SlurmdLogFile=${state}/log/slurmd.log
SlurmctldPort=6817
SlurmdPort=6818
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
MpiDefault=none
ReturnToService=2
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
${node} NodeAddr=127.0.0.1 State=UNKNOWN
PartitionName=local Nodes=${host} Default=YES MaxTime=INFINITE State=UP
CONF
}

start() {
    need_root
    install_packages
    start_munge
    if ! sinfo >/dev/null 2>&1; then
        write_conf
        slurmctld -f "$conf"
        slurmd -f "$conf"
    fi
    for _ in $(seq 100); do
        if sinfo -h -o '%t' 2>/dev/null | grep -Eq '^(idle|mix|alloc)'; then
            sinfo
            echo "export SLURM_CONF=$conf"
            return
        fi
        sleep 0.2
    done
    echo "local-cluster.sh: the node did not come up; see $state/log/" >&2
    sinfo || true
    exit 1
}

stop() {
    for d in slurmd slurmctld; do
        if [ -s "$state/$d.pid" ]; then
            kill "$(cat "$state/$d.pid")" 2>/dev/null || true
        fi
    done
    pkill -x munged 2>/dev/null || true
    echo "stopped (state kept in $state)"
}

case ${1:-start} in
start) start ;;
stop) stop ;;
status) sinfo && squeue ;;
*)
    echo "usage: $0 start|status|stop" >&2
    exit 2
    ;;
esac
