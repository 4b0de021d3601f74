#!/usr/bin/env python3
"""Reads every frame of a LeRobot v3.0 dataset with pyarrow (state and action to numpy, PNG
images decoded with PIL to uint8 arrays, as Hugging Face `datasets.Image` would) and prints
{"frames", "seconds", "fps"} as JSON. The baseline of the Rust reader's throughput figure.

Usage: bench_read.py DATASET_ROOT
"""

import io
import json
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from PIL import Image


def main(root):
    root = Path(root)
    info = json.loads((root / "meta/info.json").read_text())
    cams = [k for k, f in info["features"].items() if f["dtype"] == "image"]
    t0 = time.perf_counter()
    frames = 0
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        pf = pq.ParquetFile(path)
        for rg in range(pf.num_row_groups):
            t = pf.read_row_group(rg)
            state = np.stack(t.column("observation.state").to_numpy(zero_copy_only=False))
            action = np.stack(t.column("action").to_numpy(zero_copy_only=False))
            for k in cams:
                imgs = [np.asarray(Image.open(io.BytesIO(v["bytes"]))) for v in t.column(k).to_pylist()]
                assert len(imgs) == len(state)
            assert len(action) == len(state)
            frames += t.num_rows
    dt = time.perf_counter() - t0
    print(json.dumps({"frames": frames, "seconds": dt, "fps": frames / dt}))


if __name__ == "__main__":
    main(sys.argv[1])
