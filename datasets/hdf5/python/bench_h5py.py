#!/usr/bin/env python3
"""Reads every frame of HDF5 demonstration files with h5py, the way a robomimic / LIBERO or
AgiBot World loader does (every per-step array of a demonstration into numpy: actions, states,
each observation key including the camera images), pass after pass until MIN_SECONDS have gone
by, and prints {"frames", "passes", "seconds", "fps"} as JSON (`frames`: one pass's): the
baseline of `examples/bench_readers.rs`.

Usage: bench_h5py.py robomimic FILE_OR_FOLDER [MIN_SECONDS] | agibot FOLDER [MIN_SECONDS]
"""

import json
import sys
import time
from pathlib import Path

import h5py


def read_all(group):
    """Every dataset below `group` into memory; returns the first axis of `actions`."""
    n = 0
    for name, item in group.items():
        if isinstance(item, h5py.Dataset):
            data = item[()]
            if name in ("actions", "timestamp"):
                n = len(data)
        else:
            read_all(item)
    return n


def robomimic(path):
    files = sorted(Path(path).glob("*.hdf5")) if Path(path).is_dir() else [Path(path)]
    frames = 0
    for f in files:
        with h5py.File(f, "r") as h:
            for demo in sorted(h["data"].keys(), key=lambda d: int(d.split("_")[-1])):
                frames += read_all(h["data"][demo])
    return frames


def agibot(root):
    frames = 0
    for f in sorted(Path(root).glob("proprio_stats/*/*/proprio_stats.h5")):
        with h5py.File(f, "r") as h:
            frames += len(h["timestamp"][()])
            for group in ("state", "action"):
                read_all(h[group])
    return frames


def main(kind, path, min_seconds):
    read = {"robomimic": robomimic, "agibot": agibot}[kind]
    t0 = time.perf_counter()
    passes = 0
    while True:
        frames = read(path)
        passes += 1
        seconds = time.perf_counter() - t0
        if seconds >= min_seconds:
            break
    print(json.dumps({"frames": frames, "passes": passes, "seconds": seconds, "fps": frames * passes / seconds}))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], float(sys.argv[3]) if len(sys.argv) > 3 else 0.0)
