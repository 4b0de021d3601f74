#!/usr/bin/env python3
"""Reads every frame of a LeRobot v3.0 dataset through LeRobot's own loader (`lerobot==0.4.4`,
`LeRobotDataset.__getitem__`: state, action and every camera as a tensor, PNG images or video
frames decoded) and prints {"frames", "seconds", "fps"} as JSON: the baseline of
`examples/bench_readers.rs`. Run with the python of `scripts/lerobot-env.sh`. Offline.

Usage: bench_lerobot.py DATASET_ROOT
"""

import json
import os
import sys
import tempfile
import time


def main(root):
    with tempfile.TemporaryDirectory(prefix="stellar-lerobot-bench-") as cache:
        os.environ["HF_HOME"] = cache
        os.environ["HF_DATASETS_CACHE"] = os.path.join(cache, "datasets")
        os.environ["HF_HUB_OFFLINE"] = "1"
        os.environ["HF_DATASETS_OFFLINE"] = "1"
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        # Opening (metadata, the parquet files as an Arrow table) is timed with the reads, as
        # Stellar's open is.
        t0 = time.perf_counter()
        ds = LeRobotDataset("stellar/bench", root=root)
        for i in range(len(ds)):
            ds[i]
        seconds = time.perf_counter() - t0
        print(json.dumps({"frames": len(ds), "seconds": seconds, "fps": len(ds) / seconds}))


if __name__ == "__main__":
    main(sys.argv[1])
