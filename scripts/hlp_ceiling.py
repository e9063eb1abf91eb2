#!/usr/bin/env python3
"""How far exact-match static HLP can go when the generator's instance choices are random.

Reads `scene-llm plan --planner symbolic --verbose` (stderr) and prints, over the episodes:
the mean share of the most frequent plan among every instance choice (the best guess's
expectation under a uniform choice), and an optimistic bound that also counts as right every
expressible episode whose goal instruction names the ground truth's first receptacle, unless that
is also where the plan goes last (as if such words always told where the object was taken from).

    scene-llm plan --planner symbolic --verbose 2>&1 >/dev/null | scripts/hlp_ceiling.py

With `--nearest DATA.jsonl.gz` it checks instead whether the expert's first picked-up object was
the instance of its class nearest the agent's start, by the number of instances (chance: 1/k).
"""
import gzip
import json
import math
import re
import sys
from collections import Counter


def nearest(path):
    """The expert's first pickup against the instance nearest the start, by instance count."""
    hits, totals = Counter(), Counter()
    for line in gzip.open(path, "rt"):
        t = json.loads(line)
        start = t["scene"]["init_action"]
        picks = [h["planner_action"] for h in t["plan"]["high_pddl"]
                 if h["planner_action"]["action"] == "PickupObject"]
        if not picks:
            continue
        cls = picks[0]["objectId"].split("|")[0]
        # coordinateObjectId holds 4 × (x, x, z, z, y, y) of the object as picked up.
        c = picks[0]["coordinateObjectId"][1]
        at = (c[0] / 4, c[2] / 4, c[4] / 4)
        poses = [o["position"] for o in t["scene"]["object_poses"]
                 if o["objectName"].split("_")[0] == cls]
        if len(poses) < 2:
            continue
        taken = min(range(len(poses)), key=lambda i: math.dist(
            (poses[i]["x"], poses[i]["z"], poses[i]["y"]), at))
        near = min(range(len(poses)), key=lambda i: math.hypot(
            poses[i]["x"] - start["x"], poses[i]["z"] - start["z"]))
        totals[len(poses)] += 1
        hits[len(poses)] += taken == near
    for k in sorted(totals):
        print(f"{k} instances: the nearest taken in {hits[k]} of {totals[k]} "
              f"({100 * hits[k] / totals[k]:.1f}%; chance {100 / k:.1f}%)")


if len(sys.argv) == 3 and sys.argv[1] == "--nearest":
    nearest(sys.argv[2])
    sys.exit(0)

# The words instructions use for the receptacles a plan's first Navigation names.
WORDS = {
    "countertop": ["counter"], "diningtable": ["table"], "sidetable": ["table", "stand"],
    "coffeetable": ["table"], "desk": ["desk"], "dresser": ["dresser", "drawers", "stand"],
    "cabinet": ["cabinet", "cupboard"], "fridge": ["fridge", "refrigerator"],
    "sinkbasin": ["sink"], "shelf": ["shelf", "shelves"], "bed": ["bed"],
    "sofa": ["sofa", "couch"], "armchair": ["chair"], "drawer": ["drawer"],
    "stoveburner": ["stove", "burner"], "toilet": ["toilet"],
    "garbagecan": ["trash", "garbage", "bin"], "microwave": ["microwave"], "cart": ["cart"],
    "ottoman": ["ottoman"], "bathtubbasin": ["tub", "bath"], "safe": ["safe"],
    "tvstand": ["tv", "stand"],
}

lines = sys.stdin.read().split("\n")
n = best = optimistic = named = 0
for i, line in enumerate(lines):
    if not re.match(r"(OK  |MISS) ", line) or i + 3 >= len(lines):
        continue
    choices = lines[i + 3]
    if not choices.startswith("  first step over every choice"):
        continue
    goal = line.split(": ", 1)[1].lower()
    truth = lines[i + 2].split(":", 1)[1].strip().split(", ")
    first = truth[0].split()
    # The last Navigation's receptacle is where things are taken to: words naming it say
    # nothing about where the object was taken from.
    navs = [s.split()[1] for s in truth if s.startswith("Navigation ") and len(s.split()) > 1]
    share = float(re.search(r"share ([0-9.]+)", choices).group(1))
    expressible = "no choice gives" not in choices
    target = first[1] if len(first) > 1 else ""
    says = any(w in goal for w in WORDS.get(target, [target])) and navs[-1:] != [target]
    n += 1
    best += share
    named += says
    optimistic += 1.0 if says and expressible else share
if n == 0:
    sys.exit("no episodes with instance choices in the input")
print(f"episodes {n}; best guess under a uniform choice {100 * best / n:.2f}%; "
      f"counting the {named} whose goal names the first receptacle as right: "
      f"{100 * optimistic / n:.2f}%")
