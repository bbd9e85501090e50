#!/usr/bin/env bash
# `movi sweep --emit-slurm` against a real Slurm: a single-node cluster on this machine
# (controller and compute daemon on localhost, as many CPUs as it has), the emitted job
# array and its collection job submitted to it, and every point's outputs checked equal to
# the same sweep run locally. Needs the Debian packages slurm-wlm and munge (.ci/run
# installs them) and root, or sudo, for the daemons. Every wait has a timeout; whatever
# happens, the daemons are stopped at the end and their logs printed on failure.
#
#   .ci/slurm.sh [MOVI]       (MOVI: the movi binary, default target/debug/movi)
set -euo pipefail
cd "$(dirname "$0")/.."

MOVI=$(realpath "${1:-target/debug/movi}")
W=$(realpath -m target/ci-slurm)
SUDO=""
if [[ $EUID -ne 0 ]]; then
  command -v sudo >/dev/null || { echo "slurm: needs root or sudo for the daemons" >&2; exit 1; }
  SUDO="sudo"
fi
for tool in slurmctld slurmd sbatch squeue munged; do
  command -v "$tool" >/dev/null || { echo "slurm: $tool not found (apt-get install slurm-wlm munge)" >&2; exit 1; }
done

rm -rf "$W"
mkdir -p "$W"/{state,spool,log,run}
host=$(hostname -s)
cpus=$(nproc)
mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
cat > "$W/slurm.conf" <<CONF
# A one-node cluster for CI (written by .ci/slurm.sh).
ClusterName=movi-ci
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$W/state
SlurmdSpoolDir=$W/spool
SlurmctldPidFile=$W/run/slurmctld.pid
SlurmdPidFile=$W/run/slurmd.pid
SlurmctldLogFile=$W/log/slurmctld.log
SlurmdLogFile=$W/log/slurmd.log
# No cgroups in a container: track processes by their parent, no task binding.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
# Keep finished jobs visible long enough for the dependency and the checks below.
MinJobAge=600
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$W/slurm.conf

started_munge=""
teardown() {
  local rc=$?
  set +e
  scancel --user="$(id -un)" >/dev/null 2>&1
  # The daemons started with this config, found by it (slurmd may not write its pid file).
  for d in slurmd slurmctld; do
    $SUDO pkill -TERM -f "^$d -f $SLURM_CONF" 2>/dev/null
  done
  for _ in $(seq 15); do
    pgrep -f "^slurm(d|ctld) -f $SLURM_CONF" >/dev/null || break
    sleep 1
  done
  $SUDO pkill -KILL -f "^slurm(d|ctld) -f $SLURM_CONF" 2>/dev/null
  [[ -n "$started_munge" ]] && $SUDO pkill -x munged
  if [[ $rc -ne 0 ]]; then
    echo "== slurm failed (exit $rc): daemon and task logs" >&2
    tail -n 40 "$W"/log/*.log "$W"/cluster/slurm-logs/*.log 2>/dev/null >&2
  fi
  exit $rc
}
trap teardown EXIT

echo "== slurm: start munge, slurmctld, slurmd ($cpus CPUs, $mem_mb MiB)"
if ! pgrep -x munged >/dev/null; then
  $SUDO mkdir -p /run/munge
  $SUDO chown munge:munge /run/munge 2>/dev/null || true
  [[ -f /etc/munge/munge.key ]] || $SUDO mungekey --create --keyfile /etc/munge/munge.key
  $SUDO munged --force
  started_munge=1
fi
$SUDO env SLURM_CONF="$SLURM_CONF" slurmctld -f "$SLURM_CONF"
$SUDO env SLURM_CONF="$SLURM_CONF" slurmd -f "$SLURM_CONF"
up=""
for _ in $(seq 60); do
  if sinfo -h -o %T 2>/dev/null | grep -qx idle; then up=1; break; fi
  sleep 1
done
[[ -n "$up" ]] || { echo "slurm: the node did not come up within 60 s" >&2; sinfo >&2 || true; exit 1; }
sinfo

# A small sweep: none and rhc, two seeds, six simulated hours (the morning rush) of the
# default city.
SWEEP_ARGS=(sweep --quiet --policy none,rhc --seeds 2 --set sim.duration_min=360)
echo "== slurm: emit, submit and wait for the job array and its collection job"
"$MOVI" "${SWEEP_ARGS[@]}" --out "$W/cluster" --emit-slurm "$W/sweep.sbatch"
jid=$(sbatch --parsable "$W/sweep.sbatch")
# The collection job runs after every task succeeded; a failed task cancels it
# (--kill-on-invalid-dep) instead of leaving it pending for ever.
timeout 900 sbatch --wait --kill-on-invalid-dep=yes --dependency="afterok:$jid" \
  "$W/sweep.sbatch.collect"
squeue -h -j "$jid" | grep -q . && { echo "slurm: array $jid still queued" >&2; exit 1; }

echo "== slurm: the same sweep locally, then every point compared"
"$MOVI" "${SWEEP_ARGS[@]}" --out "$W/local"
cat > "$W/same_points.py" <<'EOF'
"""Every point the local sweep wrote exists on the cluster with the same outputs: Parquet
files byte-identical, except the one timing column (rhc_solves.parquet's solve_seconds,
wall-clock time of each LP), which must match in everything else; manifests complete and
listing the same outputs."""
import json, sys
from pathlib import Path
import polars as pl

TIMING = {"rhc_solves.parquet": ["solve_seconds"]}

local, cluster, expected = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
points = sorted(p.parent for p in local.rglob("manifest.json"))
assert len(points) == expected, f"expected {expected} points, found {len(points)}"
volatile = {"wall_seconds"}
for p in points:
    rel = p.relative_to(local)
    q = cluster / rel
    for f in sorted(p.glob("*.parquet")):
        g = q / f.name
        assert g.exists(), f"{rel}/{f.name} missing on the cluster"
        if f.name in TIMING:
            a, b = (pl.read_parquet(x).drop(TIMING[f.name]) for x in (f, g))
            assert a.equals(b), f"{rel}/{f.name} differs beyond its timing columns"
        else:
            assert f.read_bytes() == g.read_bytes(), f"{rel}/{f.name} differs"
    a, b = (json.loads((d / "manifest.json").read_text()) for d in (p, q))
    strip = lambda m: {k: v for k, v in m.items() if k not in volatile}
    assert strip(a).keys() == strip(b).keys(), f"{rel}: manifest keys differ"
    assert a["complete"] and b["complete"], rel
    names = lambda m: sorted((o["file"], o["rows"]) for o in m["outputs"])
    assert names(a) == names(b), f"{rel}: manifests list different outputs or row counts"
print(f"{len(points)} points: outputs byte-identical on the cluster and locally")
EOF
python3 "$W/same_points.py" "$W/local" "$W/cluster" 4
"$MOVI" compare "$W/local" > "$W/local-compare.txt"
diff "$W/local-compare.txt" "$W/cluster/compare.txt"

echo "== slurm: a task signalled as Slurm signals before a preemption or its time limit"
# One longer point (three days of the default city with RHC: about 11 s on the 2-core
# development machine with the dev-profile binary). Once it runs, its batch shell gets SIGTERM (what
# --signal=B:TERM@60 and a preemption send): movi must snapshot and exit 75, the script
# requeue the task, and the requeued task resume the point to the same bytes as a run
# never interrupted.
PRE_ARGS=(sweep --quiet --policy rhc --seeds 1 --set sim.duration_min=4320)
"$MOVI" "${PRE_ARGS[@]}" --out "$W/preempt" --emit-slurm "$W/preempt.sbatch"
pjid=$(sbatch --parsable "$W/preempt.sbatch")
task="${pjid}_0"
# One field of the task's record ('' while scontrol cannot show it); never fails, so that
# set -e does not end the script inside a $(...).
job_field() {
  { scontrol -o show job "$task" 2>/dev/null || true; } |
    awk -v k="$1=" '{ for (i = 1; i <= NF; i++) if (index($i, k) == 1) { print substr($i, length(k) + 1); exit } }'
}
point="$W/preempt/policy=rhc/sim_duration_min=4320/seed=1"
running=""
for _ in $(seq 300); do
  # The run has started once its tables are being spooled.
  if [[ "$(job_field JobState)" == RUNNING && -d "$point/.movi-snapshot/spool" ]]; then
    running=1; break
  fi
  sleep 0.5
done
[[ -n "$running" ]] || { echo "slurm: task $task did not start within 150 s" >&2; exit 1; }
sleep 1
scancel --batch --signal=TERM "$task"
state=""
for _ in $(seq 900); do
  state=$(job_field JobState)
  restarts=$(job_field Restarts)
  [[ "$state" == COMPLETED && "${restarts:-0}" -ge 1 ]] && break
  [[ "$state" =~ ^(FAILED|CANCELLED|TIMEOUT|NODE_FAIL|OUT_OF_MEMORY)$ ]] && break
  sleep 1
done
echo "task $task: $state after ${restarts:-0} restart(s)"
[[ "$state" == COMPLETED && "${restarts:-0}" -ge 1 ]] || {
  echo "slurm: the signalled task did not requeue and complete (state $state)" >&2
  scontrol show job "$task" >&2 || true
  exit 1
}
# The task's log (appended to across attempts) shows the stop and the resume.
grep -q "point 0: stopped after tick" "$W"/preempt/slurm-logs/*.log &&
  grep -q "point 0: resuming from its snapshot" "$W"/preempt/slurm-logs/*.log || {
  echo "slurm: the task's log does not show a snapshot stop and a resume:" >&2
  cat "$W"/preempt/slurm-logs/*.log >&2; exit 1; }
"$MOVI" "${PRE_ARGS[@]}" --out "$W/preempt-local"
python3 "$W/same_points.py" "$W/preempt-local" "$W/preempt" 1
echo "== slurm: passed (array $jid; signalled and requeued task $task)"
