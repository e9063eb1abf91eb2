#!/usr/bin/env python3
"""How much a checkpoint's projection keeps its 3D tokens apart.

    python3 scripts/projection_spread.py FEATURES.safetensors PROJECTOR.safetensors...

FEATURES is a training folder's `features.safetensors` (blocks of 390-wide voxel features; the
first 50 blocks are read). For each projection (`Linear → GELU(tanh) → Linear`, as
`planner::model::projector`): the mean norm of the projected tokens, the norm of their mean, and
the mean norm of what is left of each once their mean is taken away (the part that differs), and
the mean cosine between 500 of them drawn by a fixed seed, beside the same cosine of the input
features. Tokens whose cosine is near 1 are one shared vector plus a small part that differs:
little for the language model to read a room from. Needs numpy and safetensors.
"""
import sys

import numpy as np
from safetensors import safe_open
from safetensors.numpy import load_file


def mean_cosine(rows, idx):
    unit = rows / np.linalg.norm(rows, axis=1, keepdims=True)
    c = unit[idx] @ unit[idx].T
    return c[np.triu_indices(len(idx), 1)].mean()


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    with safe_open(sys.argv[1], "np") as f:
        keys = list(f.keys())[:50]
        x = np.concatenate([f.get_tensor(k).reshape(-1, 390) for k in keys])
    idx = np.random.default_rng(0).choice(len(x), min(500, len(x)), replace=False)
    print(f"{len(x)} input tokens: mean cosine {mean_cosine(x, idx):.3f}")
    for path in sys.argv[2:]:
        p = load_file(path)
        h = x @ p["fc1.weight"].T + p["fc1.bias"]
        g = 0.5 * h * (1 + np.tanh(0.7978845608 * (h + 0.044715 * h**3)))
        y = g @ p["fc2.weight"].T + p["fc2.bias"]
        print(f"{path}: token norm {np.linalg.norm(y, axis=1).mean():.2f}, "
              f"norm of their mean {np.linalg.norm(y.mean(0)):.2f}, "
              f"part that differs {np.linalg.norm(y - y.mean(0), axis=1).mean():.2f}, "
              f"mean cosine {mean_cosine(y, idx):.3f}")


if __name__ == "__main__":
    main()
