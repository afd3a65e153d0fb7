#!/usr/bin/env python3
"""The hand-off ratios the docs report: framework median / bare Asio channel median (capacity 1), in one run.

Usage: bench_ratios.py DIR   (DIR holds handoff.json, lead_gate.json, repair_interrupt.json from Google Benchmark)
"""
import json
import os
import sys

print("\nframework / bare channel (capacity 1), medians of the same run:")
for scenario in ("handoff", "lead_gate", "repair_interrupt"):
    runs = json.load(open(os.path.join(sys.argv[1], scenario + ".json")))["benchmarks"]
    med = {r["run_name"]: r for r in runs if r.get("aggregate_name") == "median"}
    fw = next(r for n, r in med.items() if n.startswith("framework/"))
    ch = next(r for n, r in med.items() if "asio_channel_handoff/capacity:1" in n)
    print(f"  {scenario:18s} {fw['real_time']:7.0f} ns (p99 {fw.get('p99_ns', 0):6.0f}) vs {ch['real_time']:5.0f} ns"
          f" (p99 {ch.get('p99_ns', 0):4.0f}): {fw['real_time'] / ch['real_time']:.2f}x")
