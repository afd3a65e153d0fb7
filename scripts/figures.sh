#!/usr/bin/env bash
# The measured figures of the README and docs/, each the output of one command. This script runs the commands,
# writes each one's output to docs/figures/NAME.txt (its first line "$ COMMAND", then the output verbatim), and
# copies each file into every doc that quotes it, as a fenced block between <!-- figure:NAME --> and
# <!-- /figure:NAME -->: one source per figure, the command's output. Nothing is built here.
#   scripts/figures.sh [NAME...]   run the figures' commands (every figure, or NAME...), then copy them into the docs
#   scripts/figures.sh --copy      copy docs/figures/*.txt into the docs; no command runs
#   scripts/figures.sh --check     exit 1 unless every block equals its file and every file is quoted (cheap: no
#                                  command runs; for the tests)
#   scripts/figures.sh --list      the figures
# The programs come from a build of the project (scripts/test.sh --plain's, or scripts/bench.sh's Release build):
#   SPOTTER_BUILD=DIR or --build DIR              tools/, examples/, tests/ (default: build/)
#   SPOTTER_BIN=FILE                              the spotter command (default: $SPOTTER_BUILD/tools/spotter)
#   SPOTTER_BENCH_BUILD=DIR or --bench-build DIR  bench/ (default: $SPOTTER_BUILD; build-bench/ is bench.sh's)
# Commands run one at a time, in a fresh temporary directory (runs write under its out/), evaluations on their
# config's lanes. A figure takes seconds to a few minutes, the benchmarks about 25 minutes together, all of them
# about 45 minutes on 2 cores.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
figures="$root/docs/figures"
all=(tabletop tabletop-per-task tabletop-tables tabletop-detector report-open correction correction-8cm ranking learn tabletop-lessons tabletop-lessons-paired prompt-cost tabletop-paper-time tabletop-overlap tabletop-32 tabletop-32-per-task perception repairs eval-lanes
  schedule bench-handoffs bench-episode-overhead bench-dispatch policy-codec policy-server-episode simservice-bench
  serve-world-hostile serve-world-rss remote-quick)

# Copies every docs/figures/NAME.txt into the docs' NAME blocks (--copy), or compares them (--check).
sync_docs() {
  /usr/bin/python3 - "$root" "$1" <<'PY'
import pathlib, re, sys
root, mode = pathlib.Path(sys.argv[1]), sys.argv[2]
docs = [root / "README.md"] + sorted((root / "docs").glob("*.md"))
block = re.compile(r"(<!-- figure:([a-z0-9-]+) -->\n)(.*?)(<!-- /figure:\2 -->)", re.S)
files = {p.stem: p.read_text() for p in (root / "docs" / "figures").glob("*.txt")}
problems, quoted = [], set()
for doc in docs:
    text = doc.read_text()
    def fenced(m):
        name = m.group(2)
        quoted.add(name)
        if name not in files:
            problems.append(f"{doc.relative_to(root)}: figure {name} has no docs/figures/{name}.txt")
            return m.group(0)
        body = "```text\n" + files[name] + ("" if files[name].endswith("\n") else "\n") + "```\n"
        if m.group(3) != body:
            problems.append(f"{doc.relative_to(root)}: figure {name} differs from docs/figures/{name}.txt")
        return m.group(1) + body + m.group(4)
    new = block.sub(fenced, text)
    if mode == "--copy" and new != text:
        doc.write_text(new)
for name in sorted(set(files) - quoted):
    problems.append(f"docs/figures/{name}.txt is quoted by no doc")
if mode == "--copy":
    problems = [p for p in problems if "differs" not in p]
for p in problems:
    print(p, file=sys.stderr)
sys.exit(1 if problems else 0)
PY
}

# Successes per task and arm in a results file (the last line of an (episode, arm) counts; infrastructure failures
# are left out, as spotter summary does).
per_task() {
  /usr/bin/python3 - "$1" <<'PY'
import json, sys, pathlib
results = pathlib.Path(sys.argv[1])
arms = json.loads((results.parent / "manifest.json").read_text())["arms"]
lines = {}
for raw in results.read_text().splitlines():
    r = json.loads(raw)
    lines[(r["task"], r["seed"], r["episode"], r["arm"])] = r
won, ran = {}, {}
for (task, _, _, arm), r in lines.items():
    if r.get("infra_failure"):
        continue
    ran[task, arm] = ran.get((task, arm), 0) + 1
    won[task, arm] = won.get((task, arm), 0) + bool(r["success"])
tasks = sorted({t for t, _ in ran})
print(f"{'successes per task':28s}" + "".join(f"{a:>14s}" for a in arms))
for t in tasks:
    print(f"{t:28s}" + "".join(f"{f'{won.get((t, a), 0)} of {ran.get((t, a), 0)}':>14s}" for a in arms))
PY
}

# Google Benchmark output as scripts/bench.sh shows it: medians and spreads of 15 repetitions interleaved at random.
bench_run() {  # $1: scenario
  "$bench/bench/spotter_bench_$1" --benchmark_repetitions=15 --benchmark_enable_random_interleaving=true \
    --benchmark_report_aggregates_only=true --benchmark_out="$work/$1.json" --benchmark_out_format=json 2>&1 |
    grep -E "^(-|Benchmark|[a-z]+/.*(median|stddev))"
}
bench_medians() {  # $1: scenario; medians of 5 repetitions
  "$bench/bench/spotter_bench_$1" --benchmark_repetitions=5 --benchmark_report_aggregates_only=true 2>&1 |
    grep -E "^(-|Benchmark|.*_median)"
}
machine() { echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(uname -sr)"; }
free_port() { /usr/bin/python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
wait_for_port() {  # $1: a port on 127.0.0.1 that a server just started is to listen on (10 s at most)
  /usr/bin/python3 -c 'import socket, sys, time
for _ in range(100):
    try: socket.create_connection(("127.0.0.1", int(sys.argv[1])), 1).close(); break
    except OSError: time.sleep(0.1)' "$1"
}
seconds_since() { /usr/bin/python3 -c "import time, sys; print(f'{time.time() - float(sys.argv[1]):.1f}')" "$1"; }

# Each figure: its command line as the reader would type it (the first line of its file), then the command.
figure() {  # $1: name
  case "$1" in
    tabletop)
      echo '$ spotter run --config configs/tabletop.toml'
      "$spotter" run --config "$root/configs/tabletop.toml" 2>/dev/null ;;
    tabletop-per-task)
      [[ -f out/tabletop/results.jsonl ]] || figure tabletop >/dev/null
      echo '$ scripts/figures.sh tabletop-per-task   # of spotter run --config configs/tabletop.toml'
      per_task out/tabletop/results.jsonl ;;
    tabletop-tables)
      [[ -f out/tabletop/results.jsonl ]] || figure tabletop >/dev/null
      echo '$ spotter tables out/tabletop   # of spotter run --config configs/tabletop.toml'
      "$spotter" tables out/tabletop ;;
    tabletop-detector)
      [[ -f out/tabletop/results.jsonl ]] || figure tabletop >/dev/null
      echo '$ spotter tables out/tabletop   # its detector table'
      "$spotter" tables out/tabletop | sed -n '/^The screener as a failure detector/,/^$/p' ;;
    correction)
      echo '$ spotter experiment correction --config configs/tabletop.toml --out out/correction'
      "$spotter" experiment correction --config "$root/configs/tabletop.toml" --out out/correction ;;
    correction-8cm)
      echo '$ spotter experiment correction --config configs/tabletop.toml --out out/correction-8cm --near-m 0.08'
      "$spotter" experiment correction --config "$root/configs/tabletop.toml" --out out/correction-8cm --near-m 0.08 ;;
    ranking)
      echo '$ spotter experiment ranking --config configs/tabletop.toml --out out/ranking'
      "$spotter" experiment ranking --config "$root/configs/tabletop.toml" --out out/ranking ;;
    learn)
      echo '$ spotter learn --config configs/tabletop.toml --out out/learn --quiet'
      "$spotter" learn --config "$root/configs/tabletop.toml" --out out/learn --quiet ;;
    tabletop-lessons)
      [[ -e lessons ]] || ln -s "$root/lessons" lessons  # the config names lessons/tabletop, from the checkout's root
      echo '$ spotter run --config configs/tabletop-lessons.toml'
      "$spotter" run --config "$root/configs/tabletop-lessons.toml" 2>/dev/null ;;
    tabletop-lessons-paired)
      [[ -f out/tabletop-lessons/results.jsonl ]] || figure tabletop-lessons >/dev/null
      echo '$ spotter tables out/tabletop-lessons --reference spotter-no-lessons   # the paired table'
      "$spotter" tables out/tabletop-lessons --reference spotter-no-lessons | sed -n '/^Against spotter-no-lessons/,/^$/p' ;;
    prompt-cost)  # the judge's prompt per context, counted from the request (scripts/vlm_prompt_counter.py)
      local port
      port=$(free_port)
      [[ -e lessons ]] || ln -s "$root/lessons" lessons
      sed -e "s|^urls = .*|urls = [\"http://127.0.0.1:$port\"]|" "$root/configs/vlm-chat.toml" >vlm-chat.toml
      /usr/bin/python3 "$root/scripts/vlm_prompt_counter.py" --port "$port" 2>/dev/null &
      server=$!  # (killed on exit too)
      wait_for_port "$port"
      echo '$ scripts/vlm_prompt_counter.py --port 8000 &   # a TEST DOUBLE: flags every window, says ok, counts tokens'
      echo '$ spotter run --config configs/vlm-chat.toml --arms spotter-no-lessons,spotter,spotter-1shot --out out/prompt-cost'
      "$spotter" run --config vlm-chat.toml --arms spotter-no-lessons,spotter,spotter-1shot --out out/prompt-cost \
        >/dev/null
      kill "$server"
      server=""
      echo '$ scripts/prompt_cost.py out/prompt-cost --reference spotter-no-lessons'
      /usr/bin/python3 "$root/scripts/prompt_cost.py" out/prompt-cost --reference spotter-no-lessons ;;
    report-open)
      [[ -f out/tabletop/results.jsonl ]] || figure tabletop >/dev/null
      echo '$ bench/report_open.py --spotter build/tools/spotter --run out/tabletop --episodes 1200'
      /usr/bin/python3 "$root/bench/report_open.py" --spotter "$spotter" --run out/tabletop --episodes 1200 ;;
    tabletop-paper-time)
      echo '$ spotter run --config configs/tabletop-paper-time.toml'
      "$spotter" run --config "$root/configs/tabletop-paper-time.toml" 2>/dev/null ;;
    tabletop-overlap)  # and paired against the paper's schedule on the same episodes
      echo '$ spotter run --config configs/tabletop-overlap.toml'
      "$spotter" run --config "$root/configs/tabletop-paper-time.toml" >/dev/null 2>&1
      "$spotter" run --config "$root/configs/tabletop-overlap.toml" 2>/dev/null
      echo '$ scripts/paired_runs.py out/tabletop-paper-time/results.jsonl out/tabletop-overlap/results.jsonl'
      /usr/bin/python3 "$root/scripts/paired_runs.py" out/tabletop-paper-time/results.jsonl \
        out/tabletop-overlap/results.jsonl ;;
    tabletop-32)
      echo '$ spotter run --config configs/tabletop.toml --set docs/figures/tabletop-32.set --arms alone,spotter --out out/tabletop-32'
      "$spotter" run --config "$root/configs/tabletop.toml" --set "$root/docs/figures/tabletop-32.set" \
        --arms alone,spotter --out out/tabletop-32 2>/dev/null ;;
    tabletop-32-per-task)
      [[ -f out/tabletop-32/results.jsonl ]] || figure tabletop-32 >/dev/null
      echo '$ scripts/figures.sh tabletop-32-per-task   # of the run above'
      per_task out/tabletop-32/results.jsonl ;;
    perception | repairs)
      local tag=$([[ "$1" == perception ]] && echo perception || echo repair)
      echo "\$ spotter_sim_tests \"[$tag]\" --reporter compact   # its warnings"
      "$build/tests/spotter_sim_tests" "[$tag]" --reporter compact | sed -n "s/.*: warning: '\(.*\)'\$/\1/p" ;;
    eval-lanes)
      echo '$ spotter_eval_lanes_bench --lanes 64'
      "$bench/bench/spotter_eval_lanes_bench" --lanes 64 ;;
    schedule)
      echo '$ spotter_schedule_bench'
      "$bench/bench/spotter_schedule_bench" ;;
    bench-handoffs)
      echo '$ scripts/bench.sh   # the hand-offs: spotter_bench_{handoff,lead_gate,repair_interrupt}'
      machine
      for scenario in handoff lead_gate repair_interrupt; do bench_run "$scenario"; done
      /usr/bin/python3 "$root/scripts/bench_ratios.py" "$work"
      ;;
    bench-episode-overhead)
      echo '$ scripts/bench.sh   # the whole episode: spotter_bench_episode_overhead'
      bench_run episode_overhead ;;
    bench-dispatch)
      echo '$ scripts/bench.sh   # the dispatch costs: spotter_bench_dispatch'
      bench_run dispatch ;;
    policy-codec)
      echo '$ spotter_bench_policy_codec --benchmark_repetitions=5 --benchmark_report_aggregates_only=true'
      bench_medians policy_codec ;;
    simservice-bench)
      echo '$ spotter_bench_simservice --benchmark_repetitions=5 --benchmark_report_aggregates_only=true'
      bench_medians simservice ;;
    policy-server-episode)
      local with_server="$root/tests/policy/fixtures/with_server.sh" example="$build/examples/spotter_policy_server"
      local mean_inference='import json, sys
spans = [e["t1_s"] - e["t0_s"] for e in map(json.loads, open(sys.argv[1])) if e["kind"] == "inference"]
print(f"whole inference (the mean inference span of the trace): {1e3 * sum(spans) / len(spans):.1f} ms")'
      echo '$ tests/policy/fixtures/with_server.sh npz_policy_server.py -- spotter_policy_server --npz http://127.0.0.1:@PORT@/timed --no-pace --trace npz.jsonl'
      "$with_server" npz_policy_server.py -- "$example" --npz 'http://127.0.0.1:@PORT@/timed' --no-pace \
        --trace npz.jsonl
      /usr/bin/python3 -c "$mean_inference" npz.jsonl
      echo '$ tests/policy/fixtures/with_server.sh openpi_server.py -- spotter_policy_server --openpi ws://127.0.0.1:@PORT@/libero/timed --cameras left,wrist --no-pace --trace openpi.jsonl'
      "$with_server" openpi_server.py -- "$example" --openpi 'ws://127.0.0.1:@PORT@/libero/timed' \
        --cameras left,wrist --no-pace --trace openpi.jsonl
      /usr/bin/python3 -c "$mean_inference" openpi.jsonl ;;
    serve-world-hostile)
      echo '$ spotter_simservice_tests "200 slow clients are cut at the header deadline while a well-behaved client is served"'
      "$build/tests/spotter_simservice_tests" \
        "200 slow clients are cut at the header deadline while a well-behaved client is served" | grep '^\[hostile\]' ;;
    serve-world-rss)
      echo '$ spotter_simservice_tests "[rss]"'
      "$build/tests/spotter_simservice_tests" "[rss]" | grep '^\[rss\]' ;;
    remote-quick)
      local port oracle_port start
      port=$(free_port) oracle_port=$(free_port)
      sed -e "s|127.0.0.1:8100|127.0.0.1:$port|" -e "s|127.0.0.1:8101|127.0.0.1:$oracle_port|" \
        "$root/configs/remote.toml" >remote.toml
      "$spotter" serve-world --port "$port" --oracle-port "$oracle_port" >/dev/null 2>&1 &
      server=$!
      wait_for_port "$port"
      echo '$ spotter serve-world --port 8100 --oracle-port 8101 &'
      echo '$ spotter run --config configs/remote.toml --set builtin:tabletop-quick --arms alone,spotter,oracle-retry'
      start=$(date +%s.%N)
      "$spotter" run --config remote.toml --set builtin:tabletop-quick --arms alone,spotter,oracle-retry \
        --out out/remote 2>/dev/null
      echo "(wall time: $(seconds_since "$start") s)"
      kill "$server"
      wait "$server" 2>/dev/null || true
      server=""
      # The same episodes in-process: the service's tasks of the quick set (it serves the one-arm tasks only).
      /usr/bin/python3 -c 'import json, sys
keys = sorted({(r["task"], r["seed"], r["episode"]) for r in map(json.loads, open(sys.argv[1]))})
print("\n".join(f"{t}:{s}:{e}" for t, s, e in keys))' out/remote/results.jsonl >served.set
      echo '$ spotter run --config configs/tabletop.toml --set SERVED --arms alone,spotter,oracle-retry --out out/local   # SERVED: the episodes above'
      start=$(date +%s.%N)
      "$spotter" run --config "$root/configs/tabletop.toml" --set served.set --arms alone,spotter,oracle-retry \
        --out out/local 2>/dev/null
      echo "(wall time: $(seconds_since "$start") s)"
      /usr/bin/python3 - out/remote/results.jsonl out/local/results.jsonl <<'PY'
import json, sys
def lines(path):  # every field but the config's hash (the world's kind is in it)
    out = {}
    for raw in open(path):
        r = json.loads(raw)
        r.pop("config")
        out[r["task"], r["seed"], r["episode"], r["arm"]] = r
    return out
remote, local = lines(sys.argv[1]), lines(sys.argv[2])
differ = sorted(k for k in remote.keys() | local.keys() if remote.get(k) != local.get(k))
print(f"result lines: {len(remote)} through the protocol, {len(local)} in-process; "
      + ("identical but for the config's hash" if not differ else f"{len(differ)} differ, e.g. {differ[0]}"))
PY
      ;;
    *) echo "unknown figure: $1 (scripts/figures.sh --list)" >&2; return 2 ;;
  esac
}

build=${SPOTTER_BUILD:-$root/build}
bench=${SPOTTER_BENCH_BUILD:-}
names=()
while (($#)); do
  case "$1" in
    --check | --copy) sync_docs "$1"; exit ;;
    --list) printf '%s\n' "${all[@]}"; exit 0 ;;
    --build) build=$(cd "$2" && pwd); shift 2 ;;
    --bench-build) bench=$(cd "$2" && pwd); shift 2 ;;
    -h | --help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) echo "unknown option: $1" >&2; exit 2 ;;
    *) names+=("$1"); shift ;;
  esac
done
build=$(cd "$build" && pwd)
bench=${bench:-$build}
spotter=${SPOTTER_BIN:-$build/tools/spotter}
((${#names[@]})) || names=("${all[@]}")
for name in "${names[@]}"; do
  [[ " ${all[*]} " == *" $name "* ]] || { echo "unknown figure: $name (scripts/figures.sh --list)" >&2; exit 2; }
done
work=$(mktemp -d)
server=""  # a server this script started (serve-world, the prompt counter)
trap '[[ -z "$server" ]] || kill "$server" 2>/dev/null; rm -rf "$work"' EXIT
mkdir -p "$figures"
cd "$work"  # every run writes under out/ here: each figure's output names the paths a user's run would
for name in "${names[@]}"; do
  start=$(date +%s.%N)
  figure "$name" >"$work/$name.txt"
  mv "$work/$name.txt" "$figures/$name.txt"
  echo "figures: $name ($(seconds_since "$start") s)" >&2
done
sync_docs --copy
