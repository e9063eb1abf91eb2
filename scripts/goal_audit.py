#!/usr/bin/env python3
"""Draw the 100 valid_seen goal instructions of the annotation audit (seed 2026) and join them
with the verdicts in data/paraphrases/goal_audit.tsv (judged by hand: does the instruction name
the task's object, destination, movable receptacle and lamp, so that a reader could recover
them?). Prints the counts and the bound they put on parameters_accuracy.

Usage: scripts/goal_audit.py [data/alfred/valid_seen.jsonl.gz]
"""
import csv
import gzip
import json
import math
import random
import sys

path = sys.argv[1] if len(sys.argv) > 1 else "data/alfred/valid_seen.jsonl.gz"
episodes = []
for line in gzip.open(path, "rt"):
    r = json.loads(line)
    for k, a in enumerate(r["turk_annotations"]["anns"]):
        episodes.append((r["task"], k, a["task_desc"].strip()))
random.seed(2026)
sample = random.sample(range(len(episodes)), 100)
verdicts = {}
with open("data/paraphrases/goal_audit.tsv") as f:
    for row in csv.DictReader(f, delimiter="\t"):
        verdicts[(row["task"], int(row["repeat_idx"]))] = row
counts = {}
for i in sample:
    task, k, goal = episodes[i]
    row = verdicts.get((task, k))
    if row is None or row["goal"] != goal:
        sys.exit(f"goal_audit.tsv has no verdict for {task}#{k}: {goal!r}")
    counts[row["verdict"]] = counts.get(row["verdict"], 0) + 1
n = len(sample)
wrong = counts.get("wrong", 0)
p = 1 - wrong / n
half = 1.96 * math.sqrt(p * (1 - p) / n)
print(f"{n} goals: " + ", ".join(f"{v} {c}" for v, c in sorted(counts.items())))
print(f"a planner that follows the words names the parameters in at most {100 * p:.0f}% "
      f"(95% interval {100 * (p - half):.0f}-{100 * (p + half):.0f}%)")
