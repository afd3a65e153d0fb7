#!/usr/bin/env bash
# scripts/slurm/eval.sbatch, run: a single-node Slurm on loopback (munged, slurmctld and slurmd, configured in a
# temporary directory and stopped on exit), the script submitted as a 2-task array over tests/slurm/set.txt, and
# `spotter summary` of the two shards compared with that of one unsharded run (and their result lines too).
#   tests/slurm/slurm_array_test.sh SPOTTER_PROGRAM
# Exit 0: equal; 1: a difference, a failed job or a drifted docs/sharding.md; 77 (skip): Slurm cannot start or run
# a job here, with the reason.
set -euo pipefail
spotter=$(realpath "${1:?usage: $0 SPOTTER_PROGRAM}")
root=$(cd "$(dirname "$0")/../.." && pwd)
script=$root/scripts/slurm/eval.sbatch
config=configs/tabletop-quick.toml set=tests/slurm/set.txt  # relative to $root, as a user would submit them
SECONDS=0

say() { echo "slurm_array_test: [${SECONDS}s] $*"; }
fail() {
  echo "slurm_array_test: FAIL: $*" >&2
  exit 1
}
skip() {
  echo "slurm_array_test: SKIP: $*" >&2
  exit 77
}

# Nothing of a surrounding job or of the user's defaults may reach our clients (inside an allocation srun would
# join it; SBATCH_PARTITION would name a partition we do not have).
for v in $(compgen -e); do
  if [[ $v == SLURM_* || $v == SBATCH_* || $v == SRUN_* || $v == SALLOC_* || $v == SPOTTER_* ]]; then unset "$v"; fi
done

tmp=$(mktemp -d "${TMPDIR:-/tmp}/spotter-slurm.XXXXXX")
munged_pid="" slurmctld_pid="" slurmd_pid=""
conf=$tmp/slurm.conf logs=$tmp/logs
mkdir -p "$logs"

# Processes of this cluster that are not our children: slurmd's job steps and what they run. slurmd passes its
# environment on, and ours carries this SLURM_CONF, which nothing else can.
ours() {
  local p
  for p in /proc/[0-9]*; do
    p=${p#/proc/}
    if grep -qzxF "SLURM_CONF=$conf" "/proc/$p/environ" 2>/dev/null; then echo "$p"; fi
  done
}
stop() {  # pid: TERM, up to 10 s, then KILL
  local pid=$1 i
  [[ -n $pid ]] || return 0
  kill -TERM "$pid" 2>/dev/null || return 0
  for ((i = 0; i < 100; i++)); do
    kill -0 "$pid" 2>/dev/null || return 0
    sleep 0.1
  done
  kill -KILL "$pid" 2>/dev/null || true
}
cleanup() {
  local rc=$? left
  set +e
  if [[ -s $tmp/job && -n $slurmctld_pid ]]; then
    SLURM_CONF=$conf timeout 10 scancel "$(cat "$tmp/job")" 2>/dev/null
  fi
  stop "$slurmd_pid"
  stop "$slurmctld_pid"
  stop "$munged_pid"
  wait 2>/dev/null
  left=$(ours)
  if [[ -n $left ]]; then
    kill -KILL $left 2>/dev/null  # unquoted: one pid a word
    sleep 0.5
    left=$(ours)
  fi
  if [[ -n $left ]]; then
    echo "slurm_array_test: FAIL: still running after SIGKILL: $left" >&2
    rc=1
  fi
  rm -rf "$tmp"
  exit "$rc"
}
trap cleanup EXIT
trap 'exit 130' INT
trap 'exit 143' TERM

# Prints a log's end, to say why something did not start or a job failed.
show() {
  local f
  for f in "$@"; do
    if [[ -s $f ]]; then
      echo "---- ${f#"$tmp"/} (last 25 lines)" >&2
      tail -n 25 "$f" >&2
    fi
  done
}

# docs/sharding.md shows the script verbatim: the fenced block after the line that says so. Checked before
# anything may skip, so that the page cannot drift even where Slurm does not run.
awk 'index($0, "scripts/slurm/eval.sbatch, verbatim") { armed = 1; next }
     armed && $0 == "```sh" { inside = 1; next }
     inside && $0 == "```" { exit }
     inside { print }' "$root/docs/sharding.md" >"$tmp/doc.sbatch"
diff -u "$script" "$tmp/doc.sbatch" >&2 ||
  fail "docs/sharding.md's block differs from scripts/slurm/eval.sbatch (above)"

for c in munged munge unmunge slurmctld slurmd sbatch srun scontrol sinfo scancel; do
  command -v "$c" >/dev/null ||
    skip "$c is not on PATH (Debian: apt-get install slurm-wlm munge, as scripts/install-deps.sh does)"
done
# The daemons run as this user, root or not (tested as root and as nobody): the jobs are this user's too, so
# slurmd needs no privilege to start their processes.
user=$(id -un 2>/dev/null) || skip "uid $(id -u) has no user name, which Slurm needs"

# Munge with its own key and socket: the system's daemon, if any, is neither needed nor touched. munged wants its
# socket's directory searchable by all and not writable by others.
chmod 755 "$tmp"
mkdir -m 755 "$tmp/munge"
sock=$tmp/munge/socket
(umask 077 && head -c 1024 /dev/urandom >"$tmp/munge/key")
munged --foreground --socket="$sock" --key-file="$tmp/munge/key" --pid-file="$tmp/munge/pid" \
  --seed-file="$tmp/munge/seed" --log-file="$logs/munged.log" >>"$logs/munged.log" 2>&1 &
munged_pid=$!
for ((i = 0; ; i++)); do
  if munge -n -S "$sock" 2>/dev/null | unmunge -S "$sock" >/dev/null 2>&1; then break; fi
  kill -0 "$munged_pid" 2>/dev/null || { show "$logs/munged.log"; skip "munged did not start (its log above)"; }
  ((i < 100)) || { show "$logs/munged.log"; skip "munged does not answer on $sock after 10 s"; }
  sleep 0.1
done

# Two free loopback ports: the controller's and the node daemon's. Free here means nothing answers on 127.0.0.1.
free() { ! (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
for ((i = 0; ; i++)); do
  port=$((20000 + RANDOM % 40000))
  if free "$port" && free "$((port + 1))"; then break; fi
  ((i < 50)) || fail "no two free loopback ports found in 50 tries"
done

# The node as slurmd sees this machine (CPUs, sockets, memory), renamed localhost: a node that claims more than
# the machine has is drained, and jobs then never start.
node=$(slurmd -C 2>/dev/null | head -n 1 || true)
if [[ $node != NodeName=* ]]; then
  node="NodeName=x CPUs=$(nproc) RealMemory=$(awk '/^MemTotal/ {print int($2 / 1024)}' /proc/meminfo)"
fi
node="NodeName=localhost NodeAddr=127.0.0.1 NodeHostname=localhost ${node#NodeName=* }"
mkdir -p "$tmp/state" "$tmp/spool"
: >"$tmp/plugstack.conf"  # no site SPANK plugins
cat >"$conf" <<EOF
# A single-node cluster on loopback for tests/slurm/slurm_array_test.sh; everything lives under $tmp.
ClusterName=spotter-test
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$port
SlurmdPort=$((port + 1))
# Bind to 127.0.0.1 only, not every address.
CommunicationParameters=NoInAddrAny
SlurmUser=$user
SlurmdUser=$user
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$sock
StateSaveLocation=$tmp/state
SlurmdSpoolDir=$tmp/spool
SlurmctldPidFile=$tmp/slurmctld.pid
SlurmdPidFile=$tmp/slurmd.pid
SlurmctldLogFile=$logs/slurmctld.log
SlurmdLogFile=$logs/slurmd.log
PlugStackConfig=$tmp/plugstack.conf
MailProg=/bin/true
# Without cgroups, which a container or sandbox may not offer.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
ReturnToService=2
KillWait=5
$node State=UNKNOWN
PartitionName=test Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF

# The daemons in the foreground of their own processes, so that their pids are ours to stop; SLURM_CONF in their
# environment marks their job steps (ours, above).
SLURM_CONF=$conf slurmctld -D -c -f "$conf" >"$logs/slurmctld.out" 2>&1 &
slurmctld_pid=$!
for ((i = 0; ; i++)); do
  if SLURM_CONF=$conf scontrol ping 2>/dev/null | grep -q "is UP"; then break; fi
  kill -0 "$slurmctld_pid" 2>/dev/null ||
    { show "$logs/slurmctld.out"; skip "slurmctld did not start (its output above)"; }
  ((i < 40)) || { show "$logs/slurmctld.out"; skip "slurmctld is not up after 20 s"; }
  sleep 0.5
done
SLURM_CONF=$conf slurmd -D -N localhost -f "$conf" >"$logs/slurmd.out" 2>&1 &
slurmd_pid=$!
for ((i = 0; ; i++)); do
  state=$(SLURM_CONF=$conf sinfo -h -n localhost -o %T 2>/dev/null || true)
  if [[ $state == idle ]]; then break; fi
  kill -0 "$slurmd_pid" 2>/dev/null || { show "$logs/slurmd.out"; skip "slurmd did not start (its output above)"; }
  ((i < 40)) || { show "$logs/slurmd.out" "$logs/slurmctld.log"; skip "the node is '$state', not idle, after 20 s"; }
  sleep 0.5
done
say "slurm up: slurmctld on 127.0.0.1:$port, slurmd on 127.0.0.1:$((port + 1))"
# A job step that does nothing: if even that cannot run, this machine cannot run jobs (a skip); from here on a
# failure is the script's or spotter's.
SLURM_CONF=$conf timeout 30 srun --quiet --time=1 true >"$logs/srun-true.log" 2>&1 ||
  { show "$logs/srun-true.log" "$logs/slurmd.log"; skip "Slurm started but cannot run a job step here (above)"; }
say "a trivial job step ran"

# The reference: the whole set in one process.
cd "$root"
"$spotter" run --config "$config" --set "$set" --out "$tmp/A" --no-traces --quiet ||
  fail "the unsharded run failed (exit $?)"
say "unsharded run done"

# The script as a user submits it: the #SBATCH lines overridden on sbatch's command line (tasks that fit this
# machine), the rest in the environment, spotter's own flags after the script. submit ARRAY [VAR=value...] waits
# for the array's tasks (ARRAY: I or I-J) and fails unless each of them completed.
submit() {
  local array=$1 job queued deadline tasks expected="" i
  shift
  env SLURM_CONF="$conf" SPOTTER_BIN="$spotter" SPOTTER_CONFIG="$config" SPOTTER_SET="$set" SPOTTER_OUT="$tmp/B" \
    SPOTTER_LANES=1 "$@" timeout 30 sbatch --parsable --export=ALL --array="$array" --cpus-per-task=1 --mem=1G \
    --time=10 --job-name=spotter-slurm-test --output="$logs/job-%A_%a.log" "$script" --no-traces --quiet \
    >"$tmp/job" 2>"$logs/sbatch.log" || { show "$logs/sbatch.log"; fail "sbatch refused the script (above)"; }
  job=$(cat "$tmp/job")
  # Polled rather than sbatch --wait, which looks every few seconds. squeue lists a job while it is pending,
  # running or completing; then scontrol still knows how each task ended.
  deadline=$((SECONDS + 120))
  while :; do
    queued=$(SLURM_CONF=$conf squeue -h --jobs="$job" -o %i 2>&1) || queued="squeue: $queued"
    if [[ -z $queued ]]; then break; fi
    if ((SECONDS >= deadline)); then
      show "$logs"/job-*.log "$logs/slurmd.log"
      fail "array job $job did not finish in 120 s: $(SLURM_CONF=$conf squeue --jobs="$job" 2>&1)"
    fi
    sleep 0.5
  done
  tasks=$(SLURM_CONF=$conf scontrol show job -o "$job" |
    sed -E 's/.*(ArrayTaskId=[^ ]*).*(JobState=[^ ]*).*(ExitCode=[^ ]*).*/\1 \2 \3/' | LC_ALL=C sort)
  for i in $(seq "${array%-*}" "${array#*-}"); do expected+="ArrayTaskId=$i JobState=COMPLETED ExitCode=0:0"$'\n'; done
  if [[ $tasks$'\n' != "$expected" ]]; then
    show "$logs"/job-*.log "$logs/slurmd.log"
    fail "array job $job (--array=$array) failed: ${tasks//$'\n'/; }"
  fi
  say "array job $job (--array=$array) done"
}

# Each task ran its own shard (not the whole set twice), and together they ran the set once: the same lines as
# the unsharded run, and the same tables.
compare() {
  [[ ! -e $tmp/B/results.jsonl ]] || fail "a task wrote $tmp/B/results.jsonl: it ran unsharded"
  [[ ! -e $tmp/B/shard-0-of-1 ]] || fail "a task ran as shard 0 of 1 ($tmp/B/shard-0-of-1): the whole set"
  for i in 0 1; do
    d=$tmp/B/shard-$i-of-2
    [[ -s $d/results.jsonl ]] || { show "$logs"/job-*.log; fail "shard $i of 2 wrote no results in $d"; }
    grep -q "\"shard\":\[$i,2\]" "$d/manifest.json" ||
      fail "$d/manifest.json is not shard $i of 2: $(cat "$d/manifest.json")"
  done
  diff -u <(LC_ALL=C sort "$tmp/A/results.jsonl") <(cat "$tmp"/B/shard-*-of-2/results.jsonl | LC_ALL=C sort) >&2 ||
    fail "the shards' result lines differ from the unsharded run's (above: - unsharded, + shards)"
  "$spotter" summary "$tmp/A" >"$tmp/summary-A.txt"
  "$spotter" summary "$tmp/B" >"$tmp/summary-B.txt"
  diff -u "$tmp/summary-A.txt" "$tmp/summary-B.txt" >&2 ||
    fail "spotter summary of the shards differs from the unsharded run's (above: - unsharded, + shards)"
  say "equal: $(wc -l <"$tmp/A/results.jsonl") result lines," \
    "in shards of $(wc -l <"$tmp/B/shard-0-of-2/results.jsonl") and $(wc -l <"$tmp/B/shard-1-of-2/results.jsonl")"
}

submit 0-1
compare
# The rerun docs/sharding.md gives for a failed shard: shard 1 as if killed before its last two episodes were
# written, then `SPOTTER_SHARDS=2 sbatch --array=1`; it must run just those, into the same directory.
shard1=$tmp/B/shard-1-of-2/results.jsonl
head -n -2 "$shard1" >"$tmp/cut" && cat "$tmp/cut" >"$shard1"
submit 1 SPOTTER_SHARDS=2
compare
echo "the summary of the shards, as of the unsharded run:"
cat "$tmp/summary-B.txt"
