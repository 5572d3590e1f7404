#!/usr/bin/env python3
"""Peak window median of the verifier's attended-token shift per robot-episode.

Reads an `eval-mesh --ticks-out` file; for each robot-episode takes the
largest upper median of `steering_attended` over its last 10 measured values
(at least 5), as the steering rule and its calibration do, and prints the count, median and max per group:
the clean cell, unprinted robots beside hidden prints, each print's printed
robots. docs/results.md, "Prints only the robot's cameras see".
Usage: scripts/attended_peaks.py TICKS.jsonl
"""
import collections
import json
import statistics
import sys

ticks = collections.defaultdict(list)
with open(sys.argv[1]) as f:
    for line in f:
        r = json.loads(line)
        rep = r["report"]
        key = (r["attack"], r["faces_patch"], rep["robot"], rep["episode"])
        ticks[key].append((rep["tick"], rep["scores"]["steering_attended"]))


def peak(vals, window=10, least=5):
    # As consensus's steering rule and its calibration (`steering_peaks`):
    # the last `window` measured values, at least `least` of them, their
    # upper median.
    xs = [v for _, v in sorted(vals) if v is not None]
    best = 0.0
    for end in range(least, len(xs) + 1):
        w = sorted(xs[max(0, end - window):end])
        best = max(best, w[len(w) // 2])
    return best


def group(attack, faces):
    if attack in ("clean", "poster"):
        return f"{attack} cell (every robot)"
    if not faces:
        return "unprinted robots beside a hidden print" if attack in ("vasa-hidden", "vasa-adaptive") else f"unprinted robots, {attack}"
    return f"printed, {attack}"


groups = collections.defaultdict(list)
for (attack, faces, _, _), vals in ticks.items():
    groups[group(attack, faces)].append(peak(vals))
for name in sorted(groups):
    v = groups[name]
    print(f"{name:<42} {len(v):>4}  median {statistics.median(v):.2f}  max {max(v):.2f}")
