#!/usr/bin/python3
"""`spotter report` in a real browser: Debian's Chromium, headless, on the report of a small run made here.

The run: three episodes (one the supervisor repairs, one the policy alone fails, one it passes) for the policy
alone and Spotter, on the embedded world. Then, from the DOM Chromium built (--dump-dom, after the page's script):
  - the page loads without a script error and draws no timeline until one is opened (they load lazily);
  - every (episode, arm) of the results is listed, once;
  - with #expand-all, each episode's timeline has exactly one element per event of its trace, kind by kind, and
    every montage the run kept of what the judge was shown is inlined;
  - #filter=arm:spotter,outcome:failed hides exactly the other episodes;
  - a screenshot (1280 px wide) of the report with the repaired episode opened, written where --screenshot says.
Run: report_browser_test.py --spotter build/tools/spotter --configs configs --screenshot out.png
"""
import argparse
import collections
import html.parser
import json
import os
import pathlib
import struct
import subprocess
import sys
import tempfile
import unittest

CHROMIUM = "/usr/bin/chromium"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--hide-scrollbars",
         "--enable-logging=stderr", "--v=0"]
SET = "PutCubeInDrawer:500:0\nPickCanToPlate:500:1\nCloseDrawer:500:0\n"
args = None
work = None


class Dom(html.parser.HTMLParser):
    """The report's episodes, their drawn events by kind, and the body's attributes."""

    def __init__(self):
        super().__init__()
        self.body = {}
        self.episodes = collections.OrderedDict()  # id -> attributes of details.ep
        self.kinds = collections.defaultdict(collections.Counter)  # id -> drawn events by data-kind
        self.montages = 0  # images of what the judge was shown
        self.box = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "body":
            self.body = a
        elif tag == "details" and "ep" in a.get("class", "").split():
            self.episodes[a["id"]] = a
        elif tag == "div" and a.get("id", "").startswith("d-"):
            self.box = a["id"][2:]
        elif self.box and "ev" in a.get("class", "").split():
            self.kinds[self.box][a["data-kind"]] += 1
        elif self.box and tag == "img" and "montage" in a.get("class", "").split():
            self.montages += a.get("src", "").startswith("data:image/jpeg;base64,")

    def handle_endtag(self, tag):
        if tag == "div":
            self.box = None


def chromium(url, *extra):
    profile = tempfile.mkdtemp(dir=work)  # a fresh profile for each start
    r = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={profile}", *extra, url], capture_output=True,
                       text=True, timeout=120)
    if r.returncode != 0:
        raise AssertionError(f"chromium exited {r.returncode}: {r.stderr[-2000:]}")
    return r


def dom(fragment):
    r = chromium(f"file://{work}/report.html#{fragment}", "--dump-dom")
    errors = [l for l in r.stderr.splitlines() if "CONSOLE" in l and ("Uncaught" in l or "Error" in l)]
    d = Dom()
    d.feed(r.stdout)
    return d, errors


def setUpModule():
    global work
    if not os.path.exists(CHROMIUM):
        raise AssertionError(f"{CHROMIUM} is missing: scripts/install-deps.sh --tests installs it")
    work = tempfile.mkdtemp(prefix="spotter-report-")
    pathlib.Path(work, "set.txt").write_text(SET)
    for command in ([args.spotter, "run", "--config", f"{args.configs}/tabletop.toml", "--set", f"{work}/set.txt",
                     "--arms", "alone,spotter", "--out", f"{work}/run", "--quiet"],
                    [args.spotter, "report", f"{work}/run", "-o", f"{work}/report.html"]):
        r = subprocess.run(command, capture_output=True, text=True, timeout=900)
        if r.returncode != 0:
            raise AssertionError(f"{command[1]} failed: {r.stderr[-3000:]}")


def results():
    return [json.loads(l) for l in pathlib.Path(work, "run", "results.jsonl").read_text().splitlines()]


def trace_kinds(line):
    counts = collections.Counter()
    for raw in pathlib.Path(work, "run", line["trace"]).read_text().splitlines():
        counts[json.loads(raw)["kind"]] += 1
    return counts


class ReportInBrowser(unittest.TestCase):
    def test_loads_lazily_and_lists_every_episode(self):
        d, errors = dom("")
        self.assertEqual(errors, [])
        self.assertEqual(d.body.get("data-ready"), "1")
        self.assertEqual(d.body.get("data-errors"), "0")
        self.assertEqual(sum(sum(c.values()) for c in d.kinds.values()), 0, "a timeline was drawn before opening")
        listed = sorted((e["data-episode"], e["data-arm"]) for e in d.episodes.values())
        expected = sorted((f'{l["task"]}:{l["seed"]}:{l["episode"]}', l["arm"]) for l in results())
        self.assertEqual(listed, expected)
        self.assertEqual(len(listed), 6)

    def test_every_event_of_every_trace_is_drawn_once(self):
        d, errors = dom("expand-all")
        self.assertEqual(errors, [])
        self.assertEqual(d.body.get("data-errors"), "0")
        by_name = {(e["data-episode"], e["data-arm"]): i for i, e in d.episodes.items()}
        repaired = 0
        for l in results():
            i = by_name[(f'{l["task"]}:{l["seed"]}:{l["episode"]}', l["arm"])]
            with self.subTest(episode=i, arm=l["arm"]):
                self.assertEqual(dict(d.kinds[i]), dict(trace_kinds(l)))
            repaired += l["interventions"] > 0
        self.assertGreater(repaired, 0, "the run should hold a repaired episode")
        self.assertGreater(sum(c["repair_segment"] for c in d.kinds.values()), 0)
        # The run kept one montage per judge call, and every one is in the page, inline.
        kept = list(pathlib.Path(work, "run", "traces").glob("*.judge-*.jpg"))
        self.assertEqual(len(kept), sum(trace_kinds(l)["judge_call"] for l in results()))
        self.assertGreater(len(kept), 0)
        self.assertTrue(all(f.read_bytes()[:3] == b"\xff\xd8\xff" for f in kept))  # JPEG
        self.assertEqual(d.montages, len(kept))

    def test_a_filter_link_selects_the_episodes(self):
        d, _ = dom("filter=arm:spotter,outcome:failed")
        shown = {i for i, e in d.episodes.items() if "hidden" not in e}
        expected = {i for i, e in d.episodes.items() if e["data-arm"] == "spotter" and e["data-outcome"] == "failed"}
        self.assertEqual(shown, expected)
        self.assertLess(len(shown), len(d.episodes))

    def test_screenshot(self):
        d, _ = dom("")
        repaired = [l for l in results() if l["arm"] == "spotter" and l["interventions"] > 0]
        self.assertTrue(repaired)
        first = repaired[0]
        target = next(i for i, e in d.episodes.items()
                      if e["data-episode"] == f'{first["task"]}:{first["seed"]}:{first["episode"]}'
                      and e["data-arm"] == "spotter")
        out = pathlib.Path(args.screenshot)
        out.unlink(missing_ok=True)
        chromium(f"file://{work}/report.html#open={target}", f"--screenshot={out}", "--window-size=1280,3000")
        data = out.read_bytes()
        self.assertEqual(data[:8], b"\x89PNG\r\n\x1a\n")
        width, height = struct.unpack(">II", data[16:24])
        self.assertEqual((width, height), (1280, 3000))
        self.assertGreater(len(data), 50_000)


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--spotter", required=True)
    parser.add_argument("--configs", required=True)
    parser.add_argument("--screenshot", required=True)
    args, rest = parser.parse_known_args()
    unittest.main(argv=[sys.argv[0], *rest])
