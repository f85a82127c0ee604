#!/usr/bin/env python3
"""Checks that an obstadiff dataset reads with zarr-python 3 and numpy as Diffusion
Policy's ReplayBuffer layout, against the facts the Rust side wrote.

Usage:
    OBSTADIFF_ZARR_CHECK_DIR=/tmp/zcheck \
        cargo test -p obstadiff-core dataset::tests::python_check_fixture
    python3 scripts/check_zarr.py /tmp/zcheck/dataset /tmp/zcheck/expected.json

Needs `pip install zarr numpy` (zarr >= 3). Exits non-zero with a message on any mismatch.
"""

import json
import math
import sys

import numpy as np
import zarr


def fail(message):
    print(f"check_zarr: FAIL: {message}", file=sys.stderr)
    sys.exit(1)


def check(condition, message):
    if not condition:
        fail(message)


def check_buffer(root, prefix, expected_ends, counts_steps):
    ends = root[f"{prefix}meta/episode_ends"][:]
    check(ends.dtype == np.int64, f"{prefix}meta/episode_ends dtype {ends.dtype}, want int64")
    check(ends.tolist() == expected_ends, f"{prefix}meta/episode_ends {ends.tolist()} != {expected_ends}")
    check(bool(np.all(np.diff(ends) > 0)), f"{prefix}meta/episode_ends not strictly increasing")
    n_total = int(ends[-1]) if len(ends) else 0
    check(n_total == counts_steps, f"{prefix}: last episode end {n_total} != manifest steps {counts_steps}")
    data = root[f"{prefix}data"]
    for key in data.array_keys():
        check(data[key].shape[0] == n_total, f"{prefix}data/{key} has {data[key].shape[0]} rows, want {n_total}")


def main():
    if len(sys.argv) != 3:
        fail("usage: check_zarr.py DATASET_DIR EXPECTED_JSON")
    dataset, expected_path = sys.argv[1], sys.argv[2]
    with open(expected_path) as f:
        expected = json.load(f)
    with open(f"{dataset}/manifest.json") as f:
        manifest = json.load(f)

    root = zarr.open_group(dataset, mode="r")
    check(root.metadata.zarr_format == 3, f"zarr_format {root.metadata.zarr_format}, want 3")

    for info in expected["arrays"]:
        a = root[info["path"]]
        check(list(a.shape) == info["shape"], f"{info['path']} shape {a.shape} != {info['shape']}")
        check(str(a.dtype) == info["dtype"], f"{info['path']} dtype {a.dtype} != {info['dtype']}")
        check(list(a.chunks) == info["chunks"], f"{info['path']} chunks {a.chunks} != {info['chunks']}")
        names = [type(c).__name__ for c in a.compressors]
        check(names == ["ZstdCodec"], f"{info['path']} compressors {names}, want zstd")

    counts = manifest["counts"]
    check(counts == expected["counts"], f"manifest counts {counts} != {expected['counts']}")
    check_buffer(root, "", expected["episode_ends"], counts["steps"])
    check_buffer(root, "replay/", expected["replay_episode_ends"], counts["replay_steps"])
    check(root["replay/g0"].shape == (counts["replay_entries"], 3), "replay/g0 shape")
    check(root["replay/start_pose"].shape == (counts["replay_entries"], 7), "replay/start_pose shape")
    check(len(manifest["scenes"]) == counts["episodes"], "one scene per episode")

    # Whole arrays as numpy, as a training script would load them.
    arrays = {s["array"] for s in expected["samples"]}
    loaded = {path: root[path][:] for path in arrays}
    for s in expected["samples"]:
        array = loaded[s["array"]]
        value = array[tuple(s["index"])]
        want = s["value"]
        if want is None:
            check(math.isnan(float(value)), f"{s['array']}{s['index']} = {value}, want NaN")
        else:
            # JSON holds the shortest decimal of the stored type; compare in that type.
            want = np.asarray(want).astype(array.dtype)
            check(value == want, f"{s['array']}{s['index']} = {value}, want {want}")

    print(
        f"check_zarr: OK: {len(expected['arrays'])} arrays, {counts['episodes']} episodes, "
        f"{counts['replay_entries']} replay entries, {len(expected['samples'])} values"
    )


if __name__ == "__main__":
    main()
