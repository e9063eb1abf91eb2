#!/usr/bin/env python3
"""Time per high-level step of a `scene-llm eval` results file: issue 35's measure.

    python3 scripts/step_time.py RESULTS.jsonl [EPISODES]

For each episode, its seconds over the high-level steps it executed (`executed_plan`); prints the
median over the episodes, their range, the total, the seconds per episode, and what EPISODES
episodes (default 820, all of valid_seen) would take on one worker at the mean per episode.
"""
import statistics
import sys

from compare_results import episodes


def per_step(path):
    rows = []
    for r in episodes(path):
        plan = r.get("executed_plan", "")
        rows.append((r["seconds"], len([s for s in plan.split(", ") if s])))
    return rows


def main():
    if len(sys.argv) not in (2, 3):
        sys.exit(__doc__)
    rows = per_step(sys.argv[1])
    if not rows:
        sys.exit(f"{sys.argv[1]}: no episodes")
    episodes = int(sys.argv[2]) if len(sys.argv) == 3 else 820
    rates = [s / n for s, n in rows if n > 0]
    total = sum(s for s, _ in rows)
    mean = total / len(rows)
    print(f"{len(rows)} episodes, {sum(n for _, n in rows)} executed high-level steps")
    print(f"time per step: median {statistics.median(rates):.2f} s "
          f"({min(rates):.2f}-{max(rates):.2f} s over the episodes)")
    print(f"total {total:.0f} s, {mean:.1f} s per episode; "
          f"{episodes} episodes on one worker: {episodes * mean / 3600:.1f} h")


if __name__ == "__main__":
    main()
