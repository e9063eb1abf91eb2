#!/usr/bin/env bash
# The long soak of the parsers' fuzz tests (tests/fuzz_parsers.rs): N inputs per parser from a
# random seed (default 1,000,000), each parser's count printed as "fuzz NAME: N inputs, none
# panicked". A panic fails with proptest's smallest input; an abort ends the run (non-zero).
# Usage: scripts/fuzz_soak.sh [N] [TEST-FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
export SCENE_LLM_FUZZ_CASES="${1:-1000000}"
# Run the test binary itself, so cargo's build lock is not held for the hours it may take.
bin=$(cargo test --release -p integration-tests --test fuzz_parsers --no-run 2>&1 |
    grep -o 'target/release/deps/fuzz_parsers-[0-9a-f]*' | tail -1)
(cd tests && "../$bin" ${2:+"$2"} --nocapture) 2>&1 | grep -E '^(fuzz |test |test result)'
