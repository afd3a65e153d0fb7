#!/usr/bin/env bash
# `spotter serve-world` as a user runs it: it prints both URLs, answers GET /v1/info on the first, refuses the
# protocol's calls on the oracle port, and exits 0 on SIGTERM saying how many requests it served.
#   serve_world_test.sh PATH/TO/spotter
set -euo pipefail
spotter=$1
exec {out}< <(exec "$spotter" serve-world --port 0 --oracle-port 0 --image-px 256 --max-sessions 2)
server=$!
trap 'kill "$server" 2>/dev/null || true' EXIT
read -r -u "$out" line
[[ "$line" =~ on\ (http://127.0.0.1:[0-9]+),\ oracle\ port\ (http://127.0.0.1:[0-9]+) ]] || { echo "no URLs in: $line"; exit 1; }
url=${BASH_REMATCH[1]}
oracle=${BASH_REMATCH[2]}
/usr/bin/python3 - "$url" "$oracle" <<'PY'
import json, sys, urllib.request, urllib.error
info = json.load(urllib.request.urlopen(sys.argv[1] + "/v1/info", timeout=10))
assert info["protocol"] == "spotter-sim" and info["version"] == 1, info
assert info["max_sessions"] == 2 and info["cameras"][0]["width"] == 256, info
try:
    urllib.request.urlopen(sys.argv[2] + "/v1/info", timeout=10)
    sys.exit("the oracle port answered /v1/info")
except urllib.error.HTTPError as e:
    assert e.code == 404 and json.load(e)["error"]["code"] == "unknown_method"
print("info ok:", len(info["tasks"]), "tasks")
PY
kill -TERM "$server"
read -r -u "$out" last
wait "$server"
trap - EXIT
[[ "$last" == stopping* ]] || { echo "unexpected last line: $last"; exit 1; }
echo "$last"
