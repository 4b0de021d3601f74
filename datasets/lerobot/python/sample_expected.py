#!/usr/bin/env python3
"""Reads a LeRobot dataset's parquet files with pyarrow (independently of the Rust reader) and
prints reference values as JSON: counts, per-episode lengths, task texts, and per episode the
first and last state/action rows, column sums and timestamps. Generated once for the real
sample into datasets/lerobot/tests/data/sample_expected.json:

    python datasets/lerobot/python/sample_expected.py datasets/lerobot/tests/data/lerobot_v3_sample \
        > datasets/lerobot/tests/data/sample_expected.json
"""

import json
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq


def main(root):
    root = Path(root)
    info = json.loads((root / "meta/info.json").read_text())
    tasks = pq.read_table(root / "meta/tasks.parquet").to_pylist()
    eps = pq.read_table(root / "meta/episodes/chunk-000/file-000.parquet",
                        columns=["episode_index", "length", "dataset_from_index", "dataset_to_index"]).to_pylist()
    data = pq.read_table(sorted((root / "data").glob("chunk-*/file-*.parquet"))[0])
    ep_col = data.column("episode_index").to_numpy()
    state = np.stack(data.column("observation.state").to_numpy(zero_copy_only=False))
    action = np.stack(data.column("action").to_numpy(zero_copy_only=False))
    ts = data.column("timestamp").to_numpy()
    out = {
        "total_episodes": info["total_episodes"],
        "total_frames": info["total_frames"],
        "fps": info["fps"],
        "rows": data.num_rows,
        "tasks": [{"task_index": t["task_index"], "task": t.get("__index_level_0__", t.get("task"))} for t in tasks],
        "episodes": [],
    }
    for e in eps:
        m = ep_col == e["episode_index"]
        out["episodes"].append({
            "episode_index": e["episode_index"],
            "length": int(m.sum()),
            "from": e["dataset_from_index"],
            "to": e["dataset_to_index"],
            "first_state": state[m][0].tolist(),
            "last_action": action[m][-1].tolist(),
            "action_sum": action[m].astype(np.float64).sum(axis=0).tolist(),
            "state_sum": state[m].astype(np.float64).sum(axis=0).tolist(),
            "last_timestamp": float(ts[m][-1]),
        })
    json.dump(out, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main(sys.argv[1])
