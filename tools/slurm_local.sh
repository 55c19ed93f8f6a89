#!/usr/bin/env bash
# A one-node SLURM cluster on this machine, for the cluster test (tests/test_cluster.py) and CI (.ci/run):
#
#   tools/slurm_local.sh start     # install SLURM and munge (Debian, as root) when missing, start munged,
#                                  # slurmctld and slurmd, wait until the node is idle and runs a job
#   tools/slurm_local.sh status    # the daemons this script started, and the node
#   tools/slurm_local.sh stop      # stop exactly the daemons that `start` started (by process id)
#
# No systemd needed: the daemons are started by hand. The configuration is /etc/slurm/slurm.conf (the
# jobstep plugin of the SLURM executor drops SLURM_CONF inside jobs, so no other path works), with no
# accounting (no slurmdbd: sacct fails, so the workflow is run with `--slurm-status-command squeue`) and
# MinJobAge=3600 (finished jobs stay visible to squeue). The process ids of the daemons it started are
# kept in $SLURM_LOCAL_STATE (default /run/kkl-fdi-slurm-local.pids); daemons it found running are
# left alone. Exit status of start: 0 up, 1 failed (naming the daemon, with the end of its log), 2 not
# possible here (not root, no apt-get for the missing packages).
set -euo pipefail

STATE=${SLURM_LOCAL_STATE:-/run/kkl-fdi-slurm-local.pids}
TIMEOUT=${SLURM_LOCAL_TIMEOUT:-60}      # seconds for the node to become idle
CONF=/etc/slurm/slurm.conf
MARK="# written by kkl-fdi tools/slurm_local.sh"
LOGDIR=/var/log/slurm
PACKAGES=(slurmctld slurmd slurm-client munge)
MEM=0                                  # the node's RealMemory (MB): 90 % of this machine's

say() { echo "[slurm-local] $*" >&2; }
cannot() { say "cannot start SLURM here: $*"; exit 2; }

alive() {  # alive PID NAME: the process PID exists and runs NAME (no reused process id)
    [[ -n "$1" && -r /proc/$1/comm ]] && [[ "$(cat "/proc/$1/comm" 2>/dev/null)" == "$2" ]]
}

record() {  # record NAME PIDFILE: wait for the daemon's pid file, keep its pid in the state file
    local name=$1 pidfile=$2 pid=""
    for _ in $(seq 50); do
        pid=$(cat "$pidfile" 2>/dev/null || true)
        alive "$pid" "$name" && break
        pid=""
        sleep 0.1
    done
    if [[ -z "$pid" ]]; then
        return 1
    fi
    echo "$name $pid" >>"$STATE"
}

node_state() { timeout 10 sinfo -h -N -o %t 2>/dev/null | head -n1 || true; }

fail() {  # fail DAEMON LOG MESSAGE: name the daemon, show its log, stop what was started
    say "FAILED: $3"
    say "last lines of $2 ($1):"
    tail -n 25 "$2" >&2 2>/dev/null || say "(no log at $2)"
    stop_daemons
    exit 1
}

install_packages() {
    local missing=()
    command -v slurmctld >/dev/null || missing+=(slurmctld)
    command -v slurmd >/dev/null || missing+=(slurmd)
    command -v sinfo >/dev/null || missing+=(slurm-client)
    command -v munged >/dev/null || [[ -x /usr/sbin/munged ]] || missing+=(munge)
    [[ ${#missing[@]} -eq 0 ]] && return 0
    command -v apt-get >/dev/null || cannot "${missing[*]} missing and no apt-get to install them"
    say "installing ${PACKAGES[*]}"
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -q >/dev/null || cannot "apt-get update failed"
    apt-get install -y -q --no-install-recommends "${PACKAGES[@]}" >/dev/null \
        || cannot "apt-get install ${PACKAGES[*]} failed"
}

write_conf() {
    if [[ -e "$CONF" ]] && ! grep -qxF "$MARK" "$CONF"; then
        say "FAILED: $CONF exists and was not written by this script: not overwriting it"
        exit 1
    fi
    MEM=$(( $(free -m | awk '/^Mem:/{print $2}') * 9 / 10 ))
    mkdir -p /etc/slurm
    cat >"$CONF" <<CONF
$MARK
ClusterName=kklfdi
SlurmctldHost=localhost
SlurmUser=slurm
AuthType=auth/munge
# the default proctrack/cgroup needs cgroup delegation (systemd)
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
# finished jobs stay visible to squeue (the executor's status command here)
MinJobAge=3600
ReturnToService=2
MailProg=/bin/true
MpiDefault=none
StateSaveLocation=/var/lib/slurm/slurmctld
SlurmdSpoolDir=/var/lib/slurm/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=$LOGDIR/slurmctld.log
SlurmdLogFile=$LOGDIR/slurmd.log
NodeName=localhost NodeAddr=127.0.0.1 CPUs=$(nproc) RealMemory=$MEM State=UNKNOWN
PartitionName=debug Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
}

start() {
    [[ "$(id -u)" -eq 0 ]] || cannot "needs root (to install packages and run the daemons)"
    if [[ -s "$STATE" ]]; then
        local name pid up=1
        while read -r name pid; do alive "$pid" "$name" || up=0; done <"$STATE"
        if [[ $up -eq 1 ]] && [[ "$(node_state)" =~ ^(idle|mix|alloc) ]]; then
            say "already up (started earlier: $(tr '\n' ' ' <"$STATE"))"
            return 0
        fi
        say "stale state file $STATE: stopping what it names first"
        stop_daemons
    fi
    if pgrep -x slurmctld >/dev/null || pgrep -x slurmd >/dev/null; then
        if [[ "$(node_state)" =~ ^(idle|mix|alloc) ]]; then
            say "a SLURM not started by this script is already up: using it (stop leaves it running)"
            return 0
        fi
        say "FAILED: slurmctld or slurmd is running (not started by this script) but no node answers"
        exit 1
    fi
    install_packages
    : >"$STATE"
    # munge: the daemon that authenticates every SLURM message
    if ! pgrep -x munged >/dev/null; then
        [[ -s /etc/munge/munge.key ]] || { mungekey --create --force >/dev/null 2>&1 \
            || dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 2>/dev/null;
            chown munge:munge /etc/munge/munge.key; chmod 0400 /etc/munge/munge.key; }
        install -d -o munge -g munge -m 0755 /run/munge
        runuser -u munge -- /usr/sbin/munged || fail munged /var/log/munge/munged.log "munged did not start"
        record munged /run/munge/munged.pid || fail munged /var/log/munge/munged.log "munged wrote no pid file"
    fi
    munge -n | unmunge | grep -q 'STATUS: *Success' \
        || fail munged /var/log/munge/munged.log "munge cannot encode and decode a credential"
    mkdir -p /var/lib/slurm/slurmctld /var/lib/slurm/slurmd "$LOGDIR"
    chown -R slurm:slurm /var/lib/slurm "$LOGDIR"
    write_conf
    : >"$LOGDIR/slurmctld.log"
    : >"$LOGDIR/slurmd.log"
    chown slurm:slurm "$LOGDIR/slurmctld.log"
    slurmctld -c || fail slurmctld "$LOGDIR/slurmctld.log" "slurmctld did not start"
    record slurmctld /run/slurmctld.pid || fail slurmctld "$LOGDIR/slurmctld.log" "slurmctld exited at start"
    slurmd -N localhost || fail slurmd "$LOGDIR/slurmd.log" "slurmd did not start"
    record slurmd /run/slurmd.pid || fail slurmd "$LOGDIR/slurmd.log" "slurmd exited at start"
    local t0=$SECONDS state=""
    while (( SECONDS - t0 < TIMEOUT )); do
        state=$(node_state)
        [[ "$state" == idle ]] && break
        sleep 1
    done
    if [[ "$state" != idle ]]; then
        local ctld_pid
        ctld_pid=$(awk '$1 == "slurmctld" {print $2}' "$STATE")
        if ! alive "$ctld_pid" slurmctld || ! timeout 10 scontrol ping >/dev/null 2>&1; then
            fail slurmctld "$LOGDIR/slurmctld.log" "the controller does not answer after ${TIMEOUT} s"
        fi
        fail slurmd "$LOGDIR/slurmd.log" "node localhost is '${state:-unknown}', not idle, after ${TIMEOUT} s"
    fi
    timeout 60 srun -n1 -t 1 true >/dev/null 2>&1 \
        || fail slurmd "$LOGDIR/slurmd.log" "the node is idle but a one-second job (srun true) did not run"
    say "up in $(( SECONDS - t0 )) s: node localhost idle, $(nproc) CPUs, RealMemory $MEM MB; started: $(tr '\n' ' ' <"$STATE")"
}

stop_daemons() {
    [[ -s "$STATE" ]] || { rm -f "$STATE"; return 0; }
    local name pid left=()
    # jobs still running on our node first (their slurmstepd would outlive slurmd)
    if command -v squeue >/dev/null && [[ -n "$(awk '$1 == "slurmctld"' "$STATE")" ]]; then
        timeout 10 squeue -h -t PD,R,CG -o %i 2>/dev/null | xargs -r timeout 10 scancel 2>/dev/null || true
        for _ in $(seq 20); do
            [[ -z "$(timeout 10 squeue -h -t PD,R,CG -o %i 2>/dev/null || true)" ]] && break
            sleep 0.5
        done
    fi
    for name in slurmd slurmctld munged; do
        pid=$(awk -v n="$name" '$1 == n {print $2}' "$STATE")
        [[ -n "$pid" ]] || continue
        if alive "$pid" "$name"; then
            local kids kid
            kids=$(pgrep -P "$pid" || true)     # slurmctld's slurmscriptd: it ends with its parent
            kill "$pid" 2>/dev/null || true
            for _ in $(seq 100); do alive "$pid" "$name" || break; sleep 0.1; done
            if alive "$pid" "$name"; then
                say "$name ($pid) still running after 10 s: SIGKILL"
                kill -9 "$pid" 2>/dev/null || true
                sleep 0.5
            fi
            for kid in $kids; do
                [[ -r /proc/$kid/comm ]] || continue
                local kname
                kname=$(cat "/proc/$kid/comm" 2>/dev/null || true)
                for _ in $(seq 50); do alive "$kid" "$kname" || break; sleep 0.1; done
                if alive "$kid" "$kname"; then kill "$kid" 2>/dev/null || true; sleep 0.5; fi
                alive "$kid" "$kname" && left+=("$kname:$kid")
            done
        fi
        alive "$pid" "$name" && left+=("$name:$pid")
    done
    if [[ ${#left[@]} -gt 0 ]]; then
        say "FAILED to stop ${left[*]}"
        return 1
    fi
    say "stopped $(tr '\n' ' ' <"$STATE")"
    rm -f "$STATE"
}

status() {
    local name pid rc=0
    if [[ -s "$STATE" ]]; then
        while read -r name pid; do
            if alive "$pid" "$name"; then echo "$name $pid running"; else echo "$name $pid gone"; rc=1; fi
        done <"$STATE"
    else
        echo "no daemons started by this script ($STATE)"
        rc=1
    fi
    if command -v sinfo >/dev/null; then timeout 10 sinfo -N 2>/dev/null || true; fi
    return $rc
}

case "${1:-}" in
    start) start ;;
    stop) stop_daemons ;;
    status) status ;;
    *) echo "usage: $0 start|stop|status" >&2; exit 64 ;;
esac
