#!/usr/bin/env bash
# The Slurm scripts on a real single-node cluster on this machine: installs slurm-wlm and munge
# where they are missing (Debian, as root), starts munged, slurmctld and slurmd on localhost
# with a generated slurm.conf and munge key in a temporary folder, evaluates 40 valid_seen
# episodes as a 4-task array plus the merge job, and checks that the merged metrics equal a
# direct `scene-llm eval` of the same 40. Midway it requeues one task (pre-emption: the task
# starts again and resumes) and cancels another (the merge then fails, naming the shard short
# of episodes; submitting again finishes it). The daemons are stopped however the test ends.
#   scripts/slurm/selftest.sh          (SCENE_LLM: the binary, default target/release/scene-llm)
set -euo pipefail
cd "$(dirname "$0")/../.."
bin=${SCENE_LLM:-$PWD/target/release/scene-llm}
[ -x "$bin" ] || { echo "selftest: no binary at $bin (cargo build --release)" >&2; exit 2; }
export SCENE_LLM=$bin
[ "$(id -u)" = 0 ] || { echo "selftest: the Slurm daemons need root" >&2; exit 2; }
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  echo "selftest: installing slurm-wlm and munge"
  apt-get install -y -q slurm-wlm munge >/dev/null ||
    { apt-get update -q >/dev/null && apt-get install -y -q slurm-wlm munge >/dev/null; }
fi
fail() { echo "selftest: FAILED: $*" >&2; exit 1; }

d=$(mktemp -d /tmp/scene-llm-slurm.XXXXXX)
stop() {
  for pid in "$d/run/slurmd.pid" "$d/run/slurmctld.pid" "$d/munge/munged.pid"; do
    [ -e "$pid" ] && kill "$(cat "$pid")" 2>/dev/null || true
  done
  sleep 1
  rm -rf "$d"
}
trap stop EXIT
mkdir -p "$d"/{munge,state,spool,run,log} /run/munge
head -c 1024 /dev/urandom > "$d/munge/munge.key"
chmod 0400 "$d/munge/munge.key"
munged --key-file="$d/munge/munge.key" --socket="$d/munge/munge.socket" \
  --pid-file="$d/munge/munged.pid" --log-file="$d/munge/munged.log" --seed-file="$d/munge/seed" -f
host=$(hostname -s)
cat > "$d/slurm.conf" <<CONF
ClusterName=selftest
SlurmctldHost=$host
AuthType=auth/munge
AuthInfo=socket=$d/munge/munge.socket
CredType=cred/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
StateSaveLocation=$d/state
SlurmdSpoolDir=$d/spool
SlurmctldPidFile=$d/run/slurmctld.pid
SlurmdPidFile=$d/run/slurmd.pid
SlurmctldLogFile=$d/log/slurmctld.log
SlurmdLogFile=$d/log/slurmd.log
SlurmUser=root
SlurmctldPort=6817
SlurmdPort=6818
ReturnToService=2
MpiDefault=none
JobAcctGatherType=jobacct_gather/none
MinJobAge=3600
NodeName=$host CPUs=$(nproc) RealMemory=2000 State=UNKNOWN
PartitionName=debug Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$d/slurm.conf
slurmctld -f "$SLURM_CONF"
slurmd -f "$SLURM_CONF"
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -q idle && break
  sleep 1
done
sinfo -h -o %T | grep -q idle || fail "the node did not come up: $(sinfo 2>&1)"
echo "selftest: cluster up ($(sinfo -h -o '%P %D %T'))"

flags=(--sample 40 --seed 0)
run=$d/out/run
mkdir -p "$d/out"
# The same 40 episodes directly, for the metrics the cluster must reproduce.
"$bin" eval "${flags[@]}" --workers "$(nproc)" --results "$d/out/direct.jsonl" \
  --json "$d/out/direct.json" > "$d/out/direct.log"

state() { scontrol show job "$1" 2>/dev/null | grep -o 'JobState=[A-Z_]*' | head -1 | cut -d= -f2; }
wait_gone() { # until squeue no longer lists the job (all its tasks) or 600 s pass
  for _ in $(seq 600); do
    [ -z "$(squeue -h -j "$1" 2>/dev/null)" ] && return 0
    sleep 1
  done
  fail "job $1 still queued after 600 s: $(squeue -j "$1")"
}
episodes_in() { [ -e "$1" ] && echo $(($(wc -l < "$1") - 1)) || echo 0; }
wait_episodes() { # until the results file $1 holds $2 episodes, or its task ends
  for _ in $(seq 600); do
    [ "$(episodes_in "$1")" -ge "$2" ] && return 0
    sleep 0.5
  done
  fail "$1 never reached $2 episodes"
}

out=$(scripts/slurm/submit.sh --shards 4 "$run" -- "${flags[@]}")
array=$(sed -n 's/^array //p' <<< "$out")
merge=$(sed -n 's/^merge //p' <<< "$out")
echo "selftest: array $array, merge $merge"
# Pre-empt task 1 midway: Slurm kills it and starts it again, and it resumes.
wait_episodes "$run/shard-1.jsonl" 2
scontrol requeue "${array}_1"
echo "selftest: requeued task 1 at $(episodes_in "$run/shard-1.jsonl") episodes"
# Cancel task 2 midway: the merge must say that shard 2 is short.
wait_episodes "$run/shard-2.jsonl" 2
scancel "${array}_2"
echo "selftest: cancelled task 2 at $(episodes_in "$run/shard-2.jsonl") episodes"
wait_gone "$array"
wait_gone "$merge"
[ "$(state "$merge")" = FAILED ] || fail "the merge of a cancelled shard ended $(state "$merge")"
grep -q "shard 2/4 (.*) holds [0-9]* of its 10 episodes" "$run/slurm/merge.out" ||
  fail "the merge did not name the short shard: $(cat "$run/slurm/merge.out")"
[ ! -e "$run/summary.json" ] || fail "a failed merge wrote a summary"
echo "selftest: the first merge failed, naming the cancelled shard:"
grep "shard 2/4" "$run/slurm/merge.out" | sed 's/^/    /'
echo "selftest: task 1 after its requeue:"
grep -E "restart|resumed" "$run/slurm/shard-1.out" | sed 's/^/    /'
grep -q "restart 1" "$run/slurm/shard-1.out" || fail "task 1 did not restart"
grep -q "resumed: [1-9][0-9]* episodes" "$run/slurm/shard-1.out" ||
  fail "task 1 did not resume: $(cat "$run/slurm/shard-1.out")"

# Submitting again finishes shard 2 (the others resume with nothing left) and merges.
out=$(scripts/slurm/submit.sh --shards 4 "$run" -- "${flags[@]}")
array=$(sed -n 's/^array //p' <<< "$out")
merge=$(sed -n 's/^merge //p' <<< "$out")
wait_gone "$array"
wait_gone "$merge"
[ "$(state "$merge")" = COMPLETED ] ||
  fail "the second merge ended $(state "$merge"): $(tail -5 "$run/slurm/merge.out")"
for i in 0 1 2 3; do
  f=$run/shard-$i.jsonl
  [ "$(episodes_in "$f")" = 10 ] || fail "$f holds $(episodes_in "$f") lines of episodes, not 10"
  dups=$(tail -n +2 "$f" | python3 -c 'import json,sys,collections
c=collections.Counter((json.loads(l)["task"],json.loads(l)["repeat_idx"]) for l in sys.stdin)
print(sum(v-1 for v in c.values()))')
  [ "$dups" = 0 ] || fail "$f holds $dups episodes twice"
done
python3 - "$d/out/direct.json" "$run/summary.json" <<'PY' || fail "the merged metrics differ"
import json, sys
direct, merged = (json.load(open(p)) for p in sys.argv[1:])
if direct != merged:
    for k in sorted(set(direct) | set(merged)):
        if direct.get(k) != merged.get(k):
            print(f"{k}: direct {direct.get(k)}, cluster {merged.get(k)}", file=sys.stderr)
    sys.exit(1)
print(f"selftest: cluster and direct agree on {merged['episodes']} episodes: "
      f"SR {100 * merged['success_rate']:.2f}, GC {100 * merged['goal_condition_rate']:.2f}")
PY
echo "selftest: passed"
