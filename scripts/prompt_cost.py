#!/usr/bin/env python3
"""What each arm's judge prompts cost, from a run's traces: judge requests (HTTP attempts, retries included) and
prompt tokens per request (as the server counted them), and the ratio to a reference arm; the screener's prompts apart.

  scripts/prompt_cost.py RESULTS_DIR [--reference ARM]
"""
import argparse
import collections
import json
import pathlib
import sys


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("results")
    parser.add_argument("--reference", default="spotter-no-lessons")
    args = parser.parse_args()
    root = pathlib.Path(args.results)
    lines = {}
    for text in (root / "results.jsonl").read_text().splitlines():
        line = json.loads(text)
        if "arm" in line and not line.get("infra_failure"):
            lines[(line["task"], line["seed"], line["episode"], line["arm"])] = line  # a rerun's line wins
    per_arm = collections.defaultdict(lambda: collections.Counter())
    for line in lines.values():
        if not line.get("trace"):
            sys.exit(f"{root}: a line without a trace ({line['task']}:{line['seed']}:{line['episode']})")
        counts = per_arm[line["arm"]]
        counts["episodes"] += 1
        for event in (root / line["trace"]).read_text().splitlines():
            event = json.loads(event)
            if event.get("kind") != "http_attempt" or event.get("cancelled"):
                continue
            role = event["detail"].split(" ", 1)[0]  # "judge" or "screener"
            counts[role + " attempts"] += 1
            counts[role + " tokens"] += event["tokens"]["in"]
    if args.reference not in per_arm:
        sys.exit(f"{root}: no episode of the reference arm {args.reference}")
    per_call = {arm: c["judge tokens"] / max(1, c["judge attempts"]) for arm, c in per_arm.items()}
    if per_call[args.reference] == 0:
        sys.exit(f"{root}: the reference arm {args.reference} made no judge request")
    print(f"{'arm':<20} {'episodes':>8} {'judge requests':>14} {'tokens/request':>14} {'x ' + args.reference:>22} "
          f"{'tokens/screening':>16}")
    for arm in sorted(per_arm):
        c = per_arm[arm]
        print(f"{arm:<20} {c['episodes']:>8} {c['judge attempts']:>14} {per_call[arm]:>14.0f} "
              f"{per_call[arm] / per_call[args.reference]:>22.2f} "
              f"{c['screener tokens'] / max(1, c['screener attempts']):>16.0f}")


if __name__ == "__main__":
    main()
