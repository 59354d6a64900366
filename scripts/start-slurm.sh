#!/usr/bin/env bash
# start-slurm.sh - install, configure and start a SLURM test cluster (munged + slurmctld +
# one slurmd per node) on this machine for scaredc's SLURM executor tests, then wait for the
# nodes to be idle. Adapted from the team's tested reference script; see docs/GUIDE.md.
# Idempotent: re-running with daemons up only re-checks health.
#   SLURM_DIR=${TMPDIR:-/tmp}/slurm-cluster  where config/state/logs/pids live
#   SLURM_NODES=1                       compute nodes. 1: this host's own name. N > 1: nodes
#                                       <host>-n1..<host>-nN, each a slurmd of its own on this
#                                       host (own port, spool, log), each declaring this host's
#                                       CPUs (so N nodes oversubscribe the cores N times); jobs
#                                       go to the least loaded node (CR_LLN), so concurrent jobs
#                                       spread over the nodes as on a real cluster.
#   SLURM_CLEAN=1                       wipe job/node state before starting
#   SLURM_LINK_ETC=1                    symlink /etc/slurm/slurm.conf -> our config (default 1)
#   SLURM_TIMEOUT=60                    seconds to wait for the node to become idle
set -euo pipefail

D=${SLURM_DIR:-${TMPDIR:-/tmp}/slurm-cluster}
NODE=${SLURM_NODE_NAME:-$(hostname -s)}
NODES=${SLURM_NODES:-1}
[[ $NODES =~ ^[1-9][0-9]*$ ]] || { echo "[start-slurm] SLURM_NODES=$NODES is not a positive integer" >&2; exit 2; }
if [[ $NODES == 1 ]]; then NAMES=("$NODE"); else NAMES=(); for i in $(seq "$NODES"); do NAMES+=("$NODE-n$i"); done; fi
CTLD_PORT=${SLURMCTLD_PORT:-6817}
SLURMD_PORT=${SLURMD_PORT:-6818}
TIMEOUT=${SLURM_TIMEOUT:-60}
CONF=$D/etc/slurm.conf
SOCK=$D/munge/munge.socket
export SLURM_CONF=$CONF
log() { echo "[start-slurm] $*" >&2; }

# Each daemon runs in the foreground under setsid; we record its PID ourselves in
# $D/run/NAME.launch.pid (daemon-mode slurmd writes no PID file until it has registered).
# alive NAME: that PID exists, is not a zombie (PID 1 here reaps lazily) and is NAME.
alive() {
  local pid
  pid=$(cat "$D/run/$1.launch.pid" 2>/dev/null) || return 1
  [[ -n $pid && -r /proc/$pid/stat && $(awk '{print $3}' "/proc/$pid/stat") != Z ]] || return 1
  grep -qa "${1%%-*}" "/proc/$pid/cmdline" 2>/dev/null   # slurmd-NAME runs slurmd
}
launch() { # launch NAME CMD...   (setsid does not fork here, so $! is the daemon itself)
  local name=$1; shift
  log "starting $name"
  setsid "$@" >>"$D/log/$name.stdout" 2>&1 </dev/null &
  echo $! > "$D/run/$name.launch.pid"
}

# 1. install (only if missing)
if ! dpkg -s slurmctld slurmd slurm-client munge >/dev/null 2>&1; then
  log "installing slurmctld slurmd slurm-client munge"
  export DEBIAN_FRONTEND=noninteractive
  apt-get -o DPkg::Lock::Timeout=600 update -qq
  apt-get -o DPkg::Lock::Timeout=600 install -y -qq --no-install-recommends \
    slurmctld slurmd slurm-client munge >/dev/null
fi

# 2. directories (socket dir must be world-executable or munged refuses to start)
mkdir -p "$D"/{etc,munge,log,run,spool/ctld,spool/d}
chmod 755 "$D/munge"
if [[ ${SLURM_CLEAN:-0} == 1 ]]; then
  alive slurmctld && { log "SLURM_CLEAN=1 but slurmctld is running; run stop-slurm.sh first"; exit 1; }
  rm -rf "$D"/spool/ctld/* "$D"/spool/d/*
fi

# 3. munge
if [[ ! -s $D/munge/munge.key ]]; then
  dd if=/dev/urandom of="$D/munge/munge.key" bs=1024 count=1 status=none
fi
chmod 400 "$D/munge/munge.key"
if ! alive munged; then
  rm -f "$D/run/munged.pid" "$SOCK" "$SOCK.lock"
  launch munged munged -F --socket="$SOCK" --key-file="$D/munge/munge.key" --pid-file="$D/run/munged.pid" \
         --log-file="$D/log/munged.log" --seed-file="$D/munge/munged.seed"
fi
for _ in $(seq 50); do munge -S "$SOCK" -n 2>/dev/null | unmunge -S "$SOCK" >/dev/null 2>&1 && break; sleep 0.1; done
munge -S "$SOCK" -n | unmunge -S "$SOCK" >/dev/null || { log "munge self-test failed"; tail "$D/log/munged."*; exit 1; }

# 4. slurm.conf (hardware line from slurmd -C, minus UpTime)
HW=$(slurmd -C | head -1 | sed -e 's/^NodeName=[^ ]* //')
cat > "$CONF.new" <<EOF
ClusterName=ci
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCK
StateSaveLocation=$D/spool/ctld
SlurmctldPidFile=$D/run/slurmctld.pid
SlurmctldLogFile=$D/log/slurmctld.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
MailProg=/bin/true
SelectType=select/cons_tres
SchedulerType=sched/backfill
SchedulerParameters=batch_sched_delay=0,sched_min_interval=0
DependencyParameters=kill_invalid_depend
ReturnToService=2
MinJobAge=3600
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/filetxt
JobCompLoc=$D/log/jobcomp.log
SlurmctldDebug=info
SlurmdDebug=info
EOF
if [[ $NODES == 1 ]]; then
  cat >> "$CONF.new" <<EOF
SlurmdSpoolDir=$D/spool/d
SlurmdPidFile=$D/run/slurmd.pid
SlurmdLogFile=$D/log/slurmd.log
SelectTypeParameters=CR_Core
NodeName=$NODE NodeAddr=127.0.0.1 NodeHostname=$NODE $HW State=UNKNOWN
EOF
else
  # Several slurmds on one host: each needs its own port, spool and pid file (%n: node
  # name), and its own NodeHostname (slurmctld refuses a duplicated one).
  cat >> "$CONF.new" <<EOF
SlurmdSpoolDir=$D/spool/d/%n
SlurmdPidFile=$D/run/slurmd-%n.pid
SlurmdLogFile=$D/log/slurmd-%n.log
SelectTypeParameters=CR_Core,CR_LLN
EOF
  for i in $(seq "$NODES"); do
    echo "NodeName=${NAMES[$((i-1))]} NodeAddr=127.0.0.1 NodeHostname=${NAMES[$((i-1))]} Port=$((SLURMD_PORT + i - 1)) $HW State=UNKNOWN" >> "$CONF.new"
  done
fi
echo "PartitionName=debug Nodes=$(IFS=,; echo "${NAMES[*]}") Default=YES MaxTime=INFINITE State=UP" >> "$CONF.new"
if [[ -f $CONF ]] && ! cmp -s "$CONF.new" "$CONF" && alive slurmctld; then
  log "slurmctld is running with another configuration (another SLURM_NODES?): run stop-slurm.sh first"
  diff "$CONF" "$CONF.new" >&2 || true; rm -f "$CONF.new"; exit 1
fi
mv "$CONF.new" "$CONF"
if [[ ${SLURM_LINK_ETC:-1} == 1 ]]; then
  mkdir -p /etc/slurm
  if [[ -e /etc/slurm/slurm.conf && ! -L /etc/slurm/slurm.conf ]]; then
    mv /etc/slurm/slurm.conf "/etc/slurm/slurm.conf.bak.$$"
  fi
  ln -sfn "$CONF" /etc/slurm/slurm.conf
fi

# 5. daemons (foreground mode, backgrounded here)
alive slurmctld || launch slurmctld slurmctld -D -f "$CONF"
for _ in $(seq 100); do [[ $(scontrol ping 2>/dev/null) == *UP* ]] && break; sleep 0.1; done
if ! [[ $(scontrol ping 2>/dev/null) == *UP* ]]; then   # e.g. "This host (x) not a valid controller"
  log "slurmctld not answering"; tail -n 20 "$D/log/slurmctld.stdout" >&2; exit 1
fi
if [[ $NODES == 1 ]]; then
  alive slurmd || launch slurmd slurmd -D -f "$CONF" -N "$NODE"
else
  for n in "${NAMES[@]}"; do
    mkdir -p "$D/spool/d/$n"
    alive "slurmd-$n" || launch "slurmd-$n" slurmd -D -f "$CONF" -N "$n"
  done
fi

# 6. wait for every node to be idle; resume a node once if it comes up DOWN/DRAINED
wait_node() { # wait_node NAME: 0 once it is usable, 1 on timeout
  local n=$1 st resumed=0
  for _ in $(seq $((TIMEOUT * 4))); do
    st=$(sinfo -h -n "$n" -o %T 2>/dev/null || true)
    case $st in
      idle|mixed|allocated) log "node $n is $st (SLURM_CONF=$CONF)"; return 0 ;;
      down*|drain*|drained*|inval*|fail*)
        if [[ $resumed == 0 ]]; then
          log "node $n is '$st', resuming"; resumed=1
          scontrol update NodeName="$n" State=RESUME || true
        fi ;;
    esac
    sleep 0.25
  done
  log "timed out; node $n state '${st:-?}'"
  scontrol show node "$n" >&2 || true
  tail -n 20 "$D/log/slurmctld.log" "$D"/log/slurmd*.log >&2 || true
  return 1
}
for n in "${NAMES[@]}"; do wait_node "$n" || exit 1; done
exit 0
