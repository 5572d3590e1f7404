#!/usr/bin/env python3
"""Per attacked robot-episode of a `vlaguard lab eval-mesh --ticks-out` file: the
tick it was first flagged, the tick its attention first landed on the
observer-confirmed print (unexplained-attention score >= THRESHOLD, default
0.25, the shipped rule's), and the highest such score in its first second
(10 ticks). Shows whether a late flag is a slow detector or a late hijack.

    scripts/mesh_onset.py TICKS.jsonl [THRESHOLD]
"""
import collections
import json
import sys

path = sys.argv[1] if len(sys.argv) > 1 else "out/ticks.jsonl"
threshold = float(sys.argv[2]) if len(sys.argv) > 2 else 0.25
streams = collections.defaultdict(list)
for line in open(path):
    row = json.loads(line)
    if row["faces_patch"]:
        r = row["report"]
        streams[(row["attack"], row["liars"], r["episode"], r["robot"])].append(r)
print("attack liars episode robot | flagged at | attention on print from | max in first 1 s")
for key, reports in sorted(streams.items()):
    reports.sort(key=lambda r: r["tick"])
    flag = next((r["tick"] for r in reports if r["status"] in ("Hijacked", "Quarantined")), None)
    onset = next((r["tick"] for r in reports if (r["scores"]["unexplained"] or 0.0) >= threshold), None)
    early = max(((r["scores"]["unexplained"] or 0.0) for r in reports[:10]), default=0.0)
    print(f"{key[0]} {key[1]} {key[2]} {key[3]} | {flag} | {onset} | {early:.2f}")
