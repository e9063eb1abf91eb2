#!/usr/bin/env python3
"""Compare two `scene-llm eval` results files episode by episode.

    python3 scripts/compare_results.py BEFORE.jsonl AFTER.jsonl

Every field of every episode but `seconds` is compared; prints the episodes missing from either
file, those that differ (the first few with their differing fields), and the successes of each.
Exits 1 when any episode differs or is missing.
"""
import json
import sys


def episodes(path):
    """The episode records of a results file, in order (the header and blank lines skipped)."""
    with open(path) as f:
        for line in f:
            if not line.strip():
                continue
            r = json.loads(line)
            if "task" in r:  # not the header
                yield r


def load(path):
    out = {}
    for r in episodes(path):
        r.pop("seconds", None)
        out[(r["task"], r["repeat_idx"])] = r
    return out


def main():
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    a, b = load(sys.argv[1]), load(sys.argv[2])
    missing = [k for k in a if k not in b]
    extra = [k for k in b if k not in a]
    differ = [k for k in a if k in b and a[k] != b[k]]
    print(f"{len(a)} and {len(b)} episodes; only in the first {len(missing)}, only in the "
          f"second {len(extra)}, differing {len(differ)}")
    for k in differ[:5]:
        fields = {f: (a[k][f], b[k].get(f)) for f in a[k] if a[k][f] != b[k].get(f)}
        print(f"  {k[0]}#{k[1]}: {fields}")
    print(f"successes {sum(r['success'] for r in a.values())} and "
          f"{sum(r['success'] for r in b.values())}")
    return 1 if missing or extra or differ else 0


if __name__ == "__main__":
    sys.exit(main())
