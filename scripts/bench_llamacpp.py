"""llama.cpp's speed on the same GGUF and prompt as `bench_inference` (the anchor of issue 18).

Prefill of a 500-token prompt and greedy decoding of 64 tokens, 2 threads, median of 3 runs.
Needs llama-cpp-python 0.3 (`pip install llama-cpp-python`, built from source here).

    python scripts/bench_llamacpp.py SmolLM2-135M-Instruct.Q4_1.gguf [more GGUF files]
"""

import os
import statistics
import sys
import time

from llama_cpp import Llama

PROMPT_TOKENS = 500
DECODE_TOKENS = 64
RUNS = 3
TEXT = (
    "Task: put a chilled apple in the sink basin. I saw: an apple on the counter "
    "top ahead, near; a fridge on the left, far, closed; a sink basin on the right, near. "
    "Completed: GotoLocation countertop, PickupObject apple. Next-step:"
)


def main() -> None:
    for path in sys.argv[1:]:
        bench(path)


def bench(path: str) -> None:
    llm = Llama(model_path=path, n_threads=2, n_threads_batch=2, n_ctx=1024, n_batch=512,
                verbose=False)
    ids: list[int] = []
    while len(ids) < PROMPT_TOKENS:
        ids += llm.tokenize((" " + TEXT).encode(), add_bos=False, special=False)
    ids = ids[:PROMPT_TOKENS]
    prefills, decodes = [], []
    for run in range(RUNS + 1):
        llm.reset()
        start = time.perf_counter()
        llm.eval(ids)
        prefill = time.perf_counter() - start
        start = time.perf_counter()
        for _ in range(DECODE_TOKENS):
            token = llm.sample(temp=0.0)
            llm.eval([token])
        decode = time.perf_counter() - start
        if run > 0:  # the first run warms up
            prefills.append(prefill)
            decodes.append(decode)
    print(f"| llama.cpp (llama-cpp-python, {os.path.basename(path)}, 2 threads) | "
          f"{PROMPT_TOKENS / statistics.median(prefills):.1f} | "
          f"{DECODE_TOKENS / statistics.median(decodes):.1f} | — | — |")


if __name__ == "__main__":
    main()
