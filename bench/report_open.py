#!/usr/bin/python3
"""How long a large run's HTML report takes to write and to open in a browser (Debian's Chromium, headless).

A run of N episodes is made from a real one by copying its (episode, arm) lines and traces under new episode
numbers (the same tasks, seeds, traces and judge montages, so the report holds N * arms real timelines); then
`spotter report` writes it, and Chromium opens it three times: the time until the page's script has run
(performance.now() at the end of it, which the page records) and the browser process's wall time (which includes
writing the whole DOM out, --dump-dom).
Run: bench/report_open.py --spotter build/tools/spotter --run out/tabletop --episodes 1200
"""
import argparse
import json
import math
import os
import pathlib
import re
import shutil
import statistics
import subprocess
import tempfile
import time

FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--spotter", required=True)
    p.add_argument("--run", required=True, help="a results directory with traces")
    p.add_argument("--episodes", type=int, default=1200)
    a = p.parse_args()
    source = pathlib.Path(a.run)
    lines = [json.loads(l) for l in (source / "results.jsonl").read_text().splitlines()]
    episodes = sorted({(l["task"], l["seed"], l["episode"]) for l in lines})
    arms = sorted({l["arm"] for l in lines})
    copies = math.ceil(a.episodes / len(episodes))
    work = pathlib.Path(tempfile.mkdtemp(prefix="spotter-report-bench-"))
    (work / "traces").mkdir()
    kept = set(episodes[: a.episodes % len(episodes) or len(episodes)])
    out = []
    montages = 0
    for k in range(copies):
        for l in lines:
            if k == copies - 1 and (l["task"], l["seed"], l["episode"]) not in kept:
                continue
            m = dict(l)
            m["episode"] = l["episode"] + 100000 * k
            if l.get("trace"):
                name = re.sub(r"\.jsonl$", f"-{k}.jsonl", os.path.basename(l["trace"]))
                os.link(source / l["trace"], work / "traces" / name)
                m["trace"] = f"traces/{name}"
                stem = (source / l["trace"]).with_suffix("")
                for montage in stem.parent.glob(stem.name + ".judge-*.jpg"):  # what the judge was shown
                    os.link(montage, work / "traces" / (name[: -len(".jsonl")] + montage.name[len(stem.name):]))
                    montages += 1
            out.append(json.dumps(m, separators=(",", ":")))
    (work / "results.jsonl").write_text("\n".join(out) + "\n")
    n_episodes = len({tuple(json.loads(l)[k] for k in ("task", "seed", "episode")) for l in out})
    start = time.monotonic()
    subprocess.run([a.spotter, "report", str(work), "-o", str(work / "report.html")], check=True,
                   capture_output=True)
    written = time.monotonic() - start
    size = (work / "report.html").stat().st_size
    ready, wall = [], []
    for i in range(3):
        start = time.monotonic()
        r = subprocess.run(["/usr/bin/chromium", *FLAGS, f"--user-data-dir={work}/profile-{i}", "--dump-dom",
                            f"file://{work}/report.html"], capture_output=True, text=True, timeout=600, check=True)
        wall.append(time.monotonic() - start)
        ready.append(int(re.search(r'data-ready-ms="(\d+)"', r.stdout).group(1)))
    print(f"report of {len(out):,} (episode, arm) pairs ({n_episodes:,} episodes x {len(arms)} arms, "
          f"from {source}) with {montages:,} montages: {size / 1e6:.1f} MB, written in {written:.1f} s")
    print(f"opened in Chromium (headless, {os.cpu_count()} cores): the page's script done after "
          f"{statistics.median(ready):,.0f} ms (median of 3: {', '.join(f'{r:,}' for r in ready)}), "
          f"the browser process {statistics.median(wall):.1f} s")
    shutil.rmtree(work)


if __name__ == "__main__":
    main()
