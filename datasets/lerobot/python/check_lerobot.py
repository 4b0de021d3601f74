#!/usr/bin/env python3
"""Loads a LeRobot v3.0 dataset with LeRobot's own loader (`lerobot==0.4.4`,
`lerobot.datasets.lerobot_dataset.LeRobotDataset`) and reports what it sees, frame by frame.
Run with the python of `scripts/lerobot-env.sh` (lerobot does not install next to the
project's torch). Offline: every file must be under ROOT.

Usage: check_lerobot.py DATASET_ROOT  -> prints a JSON report on stdout.

Reported: the loader's episode and frame counts, the task table (texts, and Stellar's
`stellar/name` column where the table has one, as the loader's frame holds it), and per episode (from the
episode metadata's index range, every frame fetched through `dataset[i]`): length, the task
strings of its frames, whether frame_index / episode_index / index run as LeRobot expects, the
first state, the last action and the first pixel of every camera in the episode's first and
last frame (video cameras decoded by LeRobot's video backend); plus the action mean and
count in `meta/stats.json` as the loader parsed them.
"""

import json
import os
import sys
import tempfile


def main(root):
    # Keep the Hugging Face caches out of the user's home and never reach for the hub.
    with tempfile.TemporaryDirectory(prefix="stellar-lerobot-check-") as cache:
        print(json.dumps(report(root, cache)))


def report(root, cache):
    os.environ["HF_HOME"] = cache
    os.environ["HF_DATASETS_CACHE"] = os.path.join(cache, "datasets")
    os.environ["HF_HUB_OFFLINE"] = "1"
    os.environ["HF_DATASETS_OFFLINE"] = "1"
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("stellar/check", root=root)
    meta = ds.meta
    by_index = meta.tasks.sort_values("task_index")
    tasks = [str(t) for t in by_index.index]
    names = None
    if "stellar/name" in by_index.columns:
        names = [None if v is None or v != v else str(v) for v in by_index["stellar/name"]]
    cams = list(meta.camera_keys)
    episodes = []
    for e in range(ds.num_episodes):
        row = meta.episodes[e]
        lo, hi = int(row["dataset_from_index"]), int(row["dataset_to_index"])
        frames = [ds[i] for i in range(lo, hi)]
        ok = all(
            int(f["frame_index"]) == j and int(f["episode_index"]) == e and int(f["index"]) == lo + j
            for j, f in enumerate(frames)
        )
        first_pixel = {
            c: [round(float(frames[0][c][ch, 0, 0]) * 255) for ch in range(3)] for c in cams
        }
        last_pixel = {
            c: [round(float(frames[-1][c][ch, 0, 0]) * 255) for ch in range(3)] for c in cams
        }
        episodes.append({
            "episode_index": int(row["episode_index"]),
            "length": len(frames),
            "tasks": sorted({f["task"] for f in frames}),
            "indices_ok": ok,
            "first_state": frames[0]["observation.state"].tolist(),
            "last_action": frames[-1]["action"].tolist(),
            "first_pixel": first_pixel,
            "last_pixel": last_pixel,
        })
    stats = meta.stats or {}
    return {
        "num_episodes": ds.num_episodes,
        "num_frames": len(ds),
        "total_tasks": meta.total_tasks,
        "tasks": tasks,
        "task_names": names,
        "episodes": episodes,
        "action_mean": stats.get("action", {}).get("mean", []).tolist() if "action" in stats else None,
        "action_count": int(stats["action"]["count"][0]) if "action" in stats else None,
    }


if __name__ == "__main__":
    main(sys.argv[1])
