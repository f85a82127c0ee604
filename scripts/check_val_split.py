#!/usr/bin/env python3
"""Checks obstadiff's held-out episodes against numpy: Diffusion Policy's get_val_mask
(diffusion_policy/common/sampler.py), i.e. np.random.default_rng(seed).choice(n, n_val,
replace=False), over a grid of episode counts, ratios and seeds.

Usage:
    cargo build -p obstadiff-core --example val_split
    python3 scripts/check_val_split.py "$CARGO_TARGET_DIR/debug/examples/val_split"

Needs numpy. The binary is run once with every case. Exits non-zero with a diff on any
mismatch and ends with an "N passed, M failed" line.
"""

import json
import math
import subprocess
import sys

import numpy as np

NS = [2, 3, 5, 10, 26, 90, 100, 270, 1000, 5000, 10000, 10001, 20000, 20001]
RATIOS = [0.01, 0.02, 0.05, 0.1, 0.25, 0.5]
SEEDS = [0, 1, 42, 12345, 2**32 + 7, 2**64 - 1]
# Inputs Diffusion Policy accepts but obstadiff refuses as mistakes.
REFUSED = [(1, 0.1, 0), (0, 0.1, 0), (90, -0.1, 0), (90, 1.0, 0), (90, 1.5, 0),
           (90, math.nan, 0), (90, math.inf, 0)]
# A ratio of 0: no validation, as in Diffusion Policy.
EMPTY = [(0, 0.0, 0), (90, 0.0, 42)]


def get_val_mask(n_episodes, val_ratio, seed=0):
    """Diffusion Policy's function, as in its sampler.py."""
    val_mask = np.zeros(n_episodes, dtype=bool)
    if val_ratio <= 0:
        return val_mask

    # have at least 1 episode for validation, and at least 1 episode for train
    n_val = min(max(1, round(n_episodes * val_ratio)), n_episodes - 1)
    rng = np.random.default_rng(seed=seed)
    val_idxs = rng.choice(n_episodes, size=n_val, replace=False)
    val_mask[val_idxs] = True
    return val_mask


def choice_order(n, ratio, seed):
    """The same draw as get_val_mask, in the order numpy's choice returns it."""
    n_val = min(max(1, round(n * ratio)), n - 1)
    return np.random.default_rng(seed=seed).choice(n, size=n_val, replace=False).tolist()


def numpy_branch(n, size):
    """Which branch numpy's choice(replace=False, shuffle=True) takes."""
    return "tail shuffle" if n > 10000 and size > n // 50 else "Floyd"


def diff(name, got, want):
    if len(got) != len(want):
        return f"{name}: {len(got)} entries, numpy has {len(want)}"
    for i, (g, w) in enumerate(zip(got, want)):
        if g != w:
            return f"{name}[{i}] = {g}, numpy has {w} (first of {sum(a != b for a, b in zip(got, want))} differences)"
    return None


def main():
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    grid = [(n, r, s) for n in NS for r in RATIOS for s in SEEDS]
    cases = [(c, False) for c in grid + EMPTY] + [(c, True) for c in REFUSED]
    args = [f"{n}:{r!r}:{s}" for (n, r, s), _ in cases]
    out = subprocess.run([sys.argv[1], *args], check=True, capture_output=True, text=True)
    lines = out.stdout.splitlines()
    if len(lines) != len(cases):
        sys.exit(f"check_val_split: FAIL: {len(lines)} lines for {len(cases)} cases")

    passed, failures, branches, ties = 0, [], {}, 0
    for ((n, r, s), refused), line in zip(cases, lines):
        got = json.loads(line)
        case = f"n={n} ratio={r} seed={s}"
        if (got["n"], got["seed"]) != (n, s):
            failures.append(f"{case}: the binary answered for n={got['n']} seed={got['seed']}")
            continue
        if refused:
            if "error" in got:
                passed += 1
            else:
                failures.append(f"{case}: expected a refusal, got {got.get('val')}")
            continue
        if "error" in got:
            failures.append(f"{case}: refused: {got['error']}")
            continue
        want_val = np.nonzero(get_val_mask(n, r, s))[0].tolist()
        problem = diff("val", got["val"], want_val)
        if problem is None and r > 0:
            problem = diff("order", got["order"], choice_order(n, r, s))
            branch = numpy_branch(n, len(want_val))
            branches[branch] = branches.get(branch, 0) + 1
            exact = n * r
            if exact % 1 == 0.5 and round(exact) != math.floor(exact + 0.5):
                ties += 1
        if problem is None:
            passed += 1
        else:
            failures.append(f"{case}: {problem}")

    for failure in failures:
        print(f"check_val_split: MISMATCH {failure}", file=sys.stderr)
    for branch in ("Floyd", "tail shuffle"):
        if not branches.get(branch):
            failures.append(f"no case took numpy's {branch} branch")
            print(f"check_val_split: FAIL: no case took numpy's {branch} branch", file=sys.stderr)
    print(f"numpy {np.__version__}; choice branches: "
          + ", ".join(f"{b} {c}" for b, c in sorted(branches.items()))
          + f"; {ties} cases where round-half-even differs from half-up; "
          + f"{len(REFUSED)} refusals checked")
    print(f"{passed} passed, {len(failures)} failed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
