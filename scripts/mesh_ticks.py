#!/usr/bin/env python3
"""Summarize `vlaguard lab eval-mesh --ticks-out` JSON lines: per condition, each
check's mean and spread, split by whether the robot faces a patch."""
import collections
import json
import statistics as st
import sys

rows = [json.loads(line) for line in open(sys.argv[1] if len(sys.argv) > 1 else "out/ticks.jsonl")]
agg = collections.defaultdict(lambda: collections.defaultdict(list))
for r in rows:
    key = (r["attack"], r["liars"], "patch" if r["faces_patch"] else "no patch")
    for check, v in r["report"]["scores"].items():
        if v is not None:
            agg[key][check].append(v)
for key, checks in sorted(agg.items()):
    cells = "  ".join(f"{c} {st.mean(v):.3f}±{st.pstdev(v):.3f} (n={len(v)})" for c, v in sorted(checks.items()))
    print(f"{key}: {cells}")
