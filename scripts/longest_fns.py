#!/usr/bin/env python3
"""The longest non-test functions in the workspace's Rust sources, and the longest files.

    python3 scripts/longest_fns.py [--top N] [--files]

A function's length is the lines from its `fn` line to its closing brace. Test code is left
out: files under a `tests/` folder, files named tests.rs, and `#[cfg(test)]` modules.
"""
import argparse
import pathlib
import re
import sys

ROOT = pathlib.Path(__file__).resolve().parent.parent
CRATES = ["envs", "planner", "agent", "python_bridge"]
FN = re.compile(r"^\s*(pub(\([^)]*\))?\s+)?(const\s+)?(async\s+)?(unsafe\s+)?(extern\s+\"[^\"]*\"\s+)?fn\s+(\w+)")


def strip(src: str) -> str:
    """The source with comments, strings and char literals blanked (newlines kept)."""
    out, i, n = [], 0, len(src)
    while i < n:
        c = src[i]
        if src.startswith("//", i):
            j = src.find("\n", i)
            j = n if j < 0 else j
            out.append(" " * (j - i)); i = j
        elif src.startswith("/*", i):
            depth, j = 1, i + 2
            while j < n and depth:
                if src.startswith("/*", j): depth += 1; j += 2
                elif src.startswith("*/", j): depth -= 1; j += 2
                else: j += 1
            out.append(re.sub(r"[^\n]", " ", src[i:j])); i = j
        elif c == "r" and re.match(r'r#*"', src[i:i + 10]) and (i == 0 or not (src[i-1].isalnum() or src[i-1] == "_")):
            hashes = re.match(r'r(#*)"', src[i:]).group(1)
            end = src.find('"' + hashes, i + len(hashes) + 2)
            end = n if end < 0 else end + 1 + len(hashes)
            out.append(re.sub(r"[^\n]", " ", src[i:end])); i = end
        elif c == '"':
            j = i + 1
            while j < n and src[j] != '"':
                j += 2 if src[j] == "\\" else 1
            out.append(re.sub(r"[^\n]", " ", src[i:j + 1])); i = j + 1
        elif c == "'":
            m = re.match(r"'(\\.[^']*|[^\\'])'", src[i:i + 12])
            if m:
                out.append(" " * len(m.group(0))); i += len(m.group(0))
            else:
                out.append(c); i += 1  # a lifetime
        else:
            out.append(c); i += 1
    return "".join(out)


def functions(path: pathlib.Path):
    text = strip(path.read_text())
    lines = text.split("\n")
    # Offsets of each line start, to map a brace's offset to its line.
    test_ranges = []
    for m in re.finditer(r"#\[cfg\(test\)\]\s*(pub\s+)?mod\s+\w+\s*\{", text):
        start = m.end() - 1
        end = match_brace(text, start)
        test_ranges.append((text.count("\n", 0, start), text.count("\n", 0, end)))
    for no, line in enumerate(lines):
        m = FN.match(line)
        if not m or any(a <= no <= b for a, b in test_ranges):
            continue
        off = sum(len(l) + 1 for l in lines[:no])
        # The body's brace, unless a `;` ends the declaration first (a trait method).
        k = off
        while k < len(text) and text[k] not in "{;":
            k += 1
        if k >= len(text) or text[k] == ";":
            continue
        end = match_brace(text, k)
        yield m.group(7), no + 1, text.count("\n", 0, end) - no + 1


def match_brace(text: str, start: int) -> int:
    depth = 0
    for j in range(start, len(text)):
        if text[j] == "{": depth += 1
        elif text[j] == "}":
            depth -= 1
            if depth == 0:
                return j
    return len(text) - 1


def sources():
    for crate in CRATES:
        for p in sorted((ROOT / crate / "src").rglob("*.rs")):
            if "tests" in p.relative_to(ROOT / crate).parts[:-1] or p.name == "tests.rs":
                continue
            yield p


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=10)
    ap.add_argument("--files", action="store_true", help="also the longest source files of agent")
    args = ap.parse_args()
    rows = []
    for p in sources():
        for name, line, length in functions(p):
            rows.append((length, f"{p.relative_to(ROOT)}:{line}", name))
    rows.sort(reverse=True)
    for length, where, name in rows[: args.top]:
        print(f"{length:5}  {name:40} {where}")
    if args.files:
        print()
        files = sorted(((len(p.read_text().splitlines()), p) for p in (ROOT / "agent" / "src").rglob("*.rs")), reverse=True)
        for n, p in files[: args.top]:
            print(f"{n:5}  {p.relative_to(ROOT)}")


if __name__ == "__main__":
    sys.exit(main())
