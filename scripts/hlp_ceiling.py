#!/usr/bin/env python3
"""How far exact-match static HLP can go when the generator's instance choices are random.

Reads `scene-llm plan --planner symbolic --verbose` (stderr) and prints, over the episodes:
the mean share of the most frequent plan among every instance choice (the best guess's
expectation under a uniform choice), and an optimistic bound that also counts as right every
expressible episode whose goal instruction names the ground truth's first receptacle (as if the
words always told where the object was taken from; often they name the destination instead).

    scene-llm plan --planner symbolic --verbose 2>&1 >/dev/null | scripts/hlp_ceiling.py
"""
import re
import sys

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
    first = lines[i + 2].split(":", 1)[1].strip().split(", ")[0].split()
    share = float(re.search(r"share ([0-9.]+)", choices).group(1))
    expressible = "no choice gives" not in choices
    target = first[1] if len(first) > 1 else ""
    says = any(w in goal for w in WORDS.get(target, [target]))
    n += 1
    best += share
    named += says
    optimistic += 1.0 if says and expressible else share
if n == 0:
    sys.exit("no episodes with instance choices in the input")
print(f"episodes {n}; best guess under a uniform choice {100 * best / n:.2f}%; "
      f"counting the {named} whose goal names the first receptacle as right: "
      f"{100 * optimistic / n:.2f}%")
