#!/usr/bin/env bash
# A single-node Slurm cluster on this machine (slurmctld + slurmd, munge), for the Slurm tests and for trying
# `dualarm workers slurm` without a cluster. Needs root; installs Debian's slurm-wlm and munge with apt where they
# are missing (as `make browser` installs chromium). Idempotent: a cluster that is already up is left as it is.
#
#   scripts/slurm_local.sh          # set up and start; prints the partition's state
#   scripts/slurm_local.sh stop     # stop slurmd, slurmctld and munged
#
# Where it cannot run (not root, no apt), it says so and exits 0: the Slurm tests then skip and say why, and
# .ci/run requires them where this machine can run them (DUALARM_REQUIRE_SLURM).
set -euo pipefail

if [ "${1:-}" = stop ]; then
  for d in slurmd slurmctld munged; do pkill -x "$d" 2>/dev/null || true; done
  exit 0
fi

if [ "$(id -u)" != 0 ]; then
  echo "note: a local Slurm cluster needs root (slurmctld, slurmd, munged): the Slurm tests will skip"; exit 0
fi
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
  if ! command -v apt-get >/dev/null; then
    echo "note: slurm-wlm and munge are missing and apt-get is not here: the Slurm tests will skip"; exit 0
  fi
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi

# munge: one key, one daemon (Slurm's authentication between its daemons and clients)
if [ ! -s /etc/munge/munge.key ]; then
  mkdir -p /etc/munge
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown munge:munge /etc/munge/munge.key && chmod 400 /etc/munge/munge.key
mkdir -p /run/munge /var/lib/munge /var/log/munge && chown munge:munge /run/munge /var/lib/munge /var/log/munge
if ! munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
  runuser -u munge -- /usr/sbin/munged --force
  for _ in $(seq 50); do munge -n 2>/dev/null | unmunge >/dev/null 2>&1 && break; sleep 0.1; done
fi

# slurm.conf: this host is the controller and the only node; no cgroup plugins (they need a cgroup hierarchy that
# containers rarely give), so processes are tracked by parentage and tasks are not bound.
host=$(hostname -s)
cpus=$(nproc)
mem_mb=$(awk '/MemTotal/ {print int($2 / 1024) - 1024}' /proc/meminfo)
conf=/etc/slurm/slurm.conf
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm
cat > "$conf.new" <<CONF
# written by dualarm's scripts/slurm_local.sh: a single-node cluster for tests
ClusterName=dualarm-local
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
# the time between a job's SIGTERM and its SIGKILL (at a time limit, on scancel): room for a warm stop
KillWait=60
InactiveLimit=0
MinJobAge=600
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
if ! cmp -s "$conf.new" "$conf"; then
  mv "$conf.new" "$conf"
  for d in slurmd slurmctld; do pkill -x "$d" 2>/dev/null || true; done
  sleep 1
else
  rm -f "$conf.new"
fi
pgrep -x slurmctld >/dev/null || /usr/sbin/slurmctld
pgrep -x slurmd >/dev/null || /usr/sbin/slurmd

# a node left down or drained by an earlier run (a daemon killed mid-job) is brought back once
state=$(sinfo -h -o %T 2>/dev/null | head -1 || true)
for _ in $(seq 100); do
  case "$state" in idle|mixed|allocated) break ;; down*|drain*) scontrol update NodeName="$host" State=RESUME >/dev/null 2>&1 || true ;; esac
  sleep 0.2
  state=$(sinfo -h -o %T 2>/dev/null | head -1 || true)
done
echo "slurm: partition debug on $host, $cpus CPUs: ${state:-not answering}"
