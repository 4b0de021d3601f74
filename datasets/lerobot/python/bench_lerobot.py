#!/usr/bin/env python3
"""Reads every frame of a LeRobot v3.0 dataset the way LeRobot's users train on it: LeRobot's
own loader (`lerobot==0.4.4`, `LeRobotDataset`: state, action and every camera as a tensor,
PNG images or video frames decoded) through a torch `DataLoader` with two worker processes
(`num_workers=2`, LeRobot's batches of 8, in order), pass after pass until MIN_SECONDS have gone
by, and prints {"frames", "passes", "seconds", "fps"} as JSON (`frames`: one pass's): the
baseline of `examples/bench_readers.rs`. Run with the python of `scripts/lerobot-env.sh`.
Offline.

Usage: bench_lerobot.py DATASET_ROOT [MIN_SECONDS]
"""

import json
import os
import sys
import tempfile
import time


def main(root, min_seconds):
    with tempfile.TemporaryDirectory(prefix="stellar-lerobot-bench-") as cache:
        os.environ["HF_HOME"] = cache
        os.environ["HF_DATASETS_CACHE"] = os.path.join(cache, "datasets")
        os.environ["HF_HUB_OFFLINE"] = "1"
        os.environ["HF_DATASETS_OFFLINE"] = "1"
        import torch
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        # Opening (metadata, the parquet files as an Arrow table) is timed with the reads, as
        # Stellar's open is.
        t0 = time.perf_counter()
        ds = LeRobotDataset("stellar/bench", root=root)
        loader = torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False, num_workers=2)
        passes = 0
        while True:
            frames = 0
            for batch in loader:
                frames += len(batch["index"])
            passes += 1
            seconds = time.perf_counter() - t0
            if seconds >= min_seconds:
                break
        if frames != len(ds):
            raise SystemExit(f"the loader gave {frames} frames of {len(ds)}")
        print(json.dumps({"frames": frames, "passes": passes, "seconds": seconds,
                          "fps": frames * passes / seconds}))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 0.0)
