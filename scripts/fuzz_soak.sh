#!/usr/bin/env bash
# The long soak of the parsers' fuzz tests (tests/fuzz_parsers.rs): N inputs per parser from a
# random seed (default 1,000,000), each parser's count printed as "fuzz NAME: N inputs, none
# panicked". A panic fails with proptest's smallest input; an abort ends the run (non-zero).
# Usage: scripts/fuzz_soak.sh [N] [TEST-FILTER]
set -euo pipefail
cd "$(dirname "$0")/.."
export SCENE_LLM_FUZZ_CASES="${1:-1000000}"
cargo test --release -p integration-tests --test fuzz_parsers ${2:+"$2"} -- --nocapture \
    --test-threads 1 2>&1 | grep -E '^(fuzz |test |test result)'
