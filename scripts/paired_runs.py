#!/usr/bin/env python3
"""Two runs of the same episodes paired, arm by arm: success (a paired bootstrap, 2,000 resamples, seeded), the
time of successful and failed episodes (the mean over each run's own: not paired), and the seams (action jump and
jerk where chunks meet, against inside chunks).
  scripts/paired_runs.py A/results.jsonl B/results.jsonl      (B against A: e.g. a faster schedule against the paper's)
The last line of an (episode, arm) counts; infrastructure failures are left out, as spotter summary does."""
import json
import random
import statistics
import sys


def load(path):
    lines = {}
    with open(path) as f:
        for number, text in enumerate(f, 1):
            if not text.strip():
                continue
            try:
                line = json.loads(text)
            except json.JSONDecodeError as e:
                sys.exit(f"{path}:{number}: not a result line: {e}")
            lines[(line["task"], line["seed"], line["episode"], line["arm"])] = line
    return {k: v for k, v in lines.items() if not v.get("infra_failure")}


def seams(lines):
    with_seams = [line["seams"] for line in lines if "seams" in line]
    if not with_seams:
        return "no seams"
    jump = statistics.mean(s["jump_mean"] for s in with_seams)
    inside = statistics.median(s["inside_change_median"] for s in with_seams)
    jerk = statistics.mean(s["jerk_mean"] for s in with_seams)
    inside_jerk = statistics.median(s["inside_jerk_median"] for s in with_seams)
    return f"seam jump {jump:.4f} = {jump / inside:.2f}x the median step inside chunks, jerk {jerk / inside_jerk:.2f}x"


def mean_time(lines, success):
    times = [line["wall_s"] for line in lines if line["success"] == success]
    return statistics.mean(times) if times else float("nan")


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    a, b = load(sys.argv[1]), load(sys.argv[2])
    for arm in sorted({k[3] for k in a} & {k[3] for k in b}):
        keys = sorted(k for k in a if k[3] == arm and k in b)
        diffs = [int(b[k]["success"]) - int(a[k]["success"]) for k in keys]
        n = len(keys)
        rng = random.Random(7)
        boot = sorted(sum(rng.choice(diffs) for _ in range(n)) / n for _ in range(2000))
        la, lb = [a[k] for k in keys], [b[k] for k in keys]
        print(f"{arm}: {n} paired episodes, success {100 * sum(d['success'] for d in la) / n:.1f}% -> "
              f"{100 * sum(d['success'] for d in lb) / n:.1f}%, {100 * sum(diffs) / n:+.1f} points "
              f"[{100 * boot[50]:+.1f}, {100 * boot[1949]:+.1f}] (A only {diffs.count(-1)}, B only {diffs.count(1)})")
        for name, ta, tb in (("successful", mean_time(la, True), mean_time(lb, True)),
                             ("failed", mean_time(la, False), mean_time(lb, False))):
            print(f"  time, {name}: {ta:.1f} s -> {tb:.1f} s ({tb / ta:.2f}x)")
        print(f"  A: {seams(la)}\n  B: {seams(lb)}")
        waits = [d.get("seam_wait_s", 0) for d in lb]
        print(f"  B: seam wait {statistics.mean(waits):.2f} s per episode, "
              f"{sum(d.get('chunks_discarded', 0) for d in lb)} replies discarded")


if __name__ == "__main__":
    main()
