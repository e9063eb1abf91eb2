#!/usr/bin/env python3
"""How soon the live demo's first step appears after Run (`scene-llm serve`).

Starts the release binary's server on a free loopback port and, for README's demo task and for
20 tasks spread over the bundled list, presses Run as the page does (POST /api/episodes with
run: true, then the event stream) and times the first `plan` and `step` events from the POST.
Beside each it prints the step's own time inside the episode (the `seconds` the loop reports),
so what the server adds shows apart from the work itself.

    cargo build --release --bin scene-llm && python3 scripts/bench_serve.py [--planner scene-llm]
"""

import argparse
import json
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import time

DEMO = "pick_heat_then_place_in_recep-Apple-None-DiningTable-26"


def request(addr, method, path, body=b""):
    host, port = addr.split(":")
    with socket.create_connection((host, int(port))) as s:
        s.sendall(
            f"{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(body)}\r\n\r\n".encode()
            + body
        )
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    head, _, payload = data.partition(b"\r\n\r\n")
    return int(head.split()[1]), json.loads(payload)


def first_step(addr, task, repeat, planner):
    """Seconds from the POST to the first plan and step events, and the step's own seconds."""
    t0 = time.perf_counter()
    status, created = request(
        addr,
        "POST",
        "/api/episodes",
        json.dumps({"task": task, "repeat": repeat, "planner": planner, "run": True}).encode(),
    )
    if status != 200:
        sys.exit(f"{task}: {status} {created}")
    host, port = addr.split(":")
    s = socket.create_connection((host, int(port)))
    s.sendall(f"GET {created['events']} HTTP/1.1\r\nHost: {addr}\r\n\r\n".encode())
    f = s.makefile("rb")
    plan = None
    name = None
    for line in f:
        line = line.decode().rstrip("\n")
        if line.startswith("event: "):
            name = line[7:]
        elif line.startswith("data: "):
            if name == "plan" and plan is None:
                plan = time.perf_counter() - t0
            if name == "step":
                step = time.perf_counter() - t0
                inside = json.loads(line[6:])["seconds"]
                s.close()  # the server stops the episode
                return plan, step, inside
            if name in ("end", "error"):
                sys.exit(f"{task}: ended before a step: {line}")
    sys.exit(f"{task}: the stream ended")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--planner", default="scene-llm")
    ap.add_argument("--binary", default="target/release/scene-llm")
    args = ap.parse_args()
    out = tempfile.mkdtemp(prefix="bench-serve-")
    server = subprocess.Popen(
        [args.binary, "serve", "127.0.0.1:0", "--out", out], stdout=subprocess.PIPE, text=True
    )
    try:
        addr = re.search(r"http://([0-9.:]+)/", server.stdout.readline()).group(1)
        (demo,) = request(addr, "GET", "/api/tasks?q=" + DEMO)[1]["tasks"]
        spread = request(addr, "GET", "/api/tasks?q=")[1]["tasks"][::10][:20]
        rows = [("demo", demo["task"], 1)] * 5 + [("spread", t["task"], 0) for t in spread]
        results = {"demo": [], "spread": []}
        for kind, task, repeat in rows:
            plan, step, inside = first_step(addr, task, repeat, args.planner)
            results[kind].append((plan, step, inside))
            print(f"{kind:6} {task[:70]:70} plan {plan:5.2f} s  step {step:5.2f} s  (in the loop {inside:5.2f} s)")
        for kind, r in results.items():
            steps = [x[1] for x in r]
            inside = [x[2] for x in r]
            plans = [x[0] for x in r]
            print(
                f"{kind}: {len(r)} runs; first step after Run: median {statistics.median(steps):.2f} s, "
                f"max {max(steps):.2f} s; first plan: median {statistics.median(plans):.2f} s; "
                f"the step's own time in the loop: median {statistics.median(inside):.2f} s"
            )
    finally:
        server.kill()


if __name__ == "__main__":
    main()
