#!/usr/bin/env python3
"""Checks a LeRobot v3.0 dataset against LeRobot's documented v3 layout with pyarrow (the
`lerobot` package itself does not install next to torch==2.15.0 / rerun-sdk==0.36.3: its
resolver pulls lerobot 0.3.2, rerun-sdk 0.22 and gymnasium 0.29). Independent of the Rust code.

Usage: check_v3.py DATASET_ROOT  -> prints a JSON report; exit status 1 when a check fails.

Checked: meta/info.json keys and features; data files at `data_path` for every episode's
(chunk, file), with one column per non-video feature and the types LeRobot's
`get_hf_features_from_features` gives (Sequence(length=n) -> fixed_size_list, Value -> scalar,
Image -> struct<bytes: binary, path: string> holding PNG bytes) and the `huggingface` schema
metadata; meta/episodes rows, over every meta/episodes/*/*.parquet (contiguous dataset_from/to_index,
lengths, data location);
meta/tasks.parquet with task text as pandas index `__index_level_0__`; meta/stats.json.
"""

import io
import json
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

INFO_KEYS = ["codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks",
             "chunks_size", "fps", "splits", "data_path", "features"]
DEFAULT = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
           "index": "int64", "task_index": "int64"}


def main(root):
    root = Path(root)
    errors = []
    info = json.loads((root / "meta/info.json").read_text())
    for k in INFO_KEYS:
        if k not in info:
            errors.append(f"info.json lacks {k}")
    if info.get("codebase_version") != "v3.0":
        errors.append(f"codebase_version {info.get('codebase_version')}")
    feats = info["features"]
    for k, dt in DEFAULT.items():
        if feats.get(k, {}).get("dtype") != dt:
            errors.append(f"feature {k} must be {dt}")

    # Every episode-metadata file, as LeRobot's loader globs them (one per writer commit).
    eps = [e for p in sorted(root.glob("meta/episodes/*/*.parquet")) for e in pq.read_table(p).to_pylist()]
    eps.sort(key=lambda e: e["episode_index"])
    expect_from = 0
    for e in eps:
        if e["dataset_from_index"] != expect_from or e["dataset_to_index"] - e["dataset_from_index"] != e["length"]:
            errors.append(f"episode {e['episode_index']} index range broken")
        expect_from = e["dataset_to_index"]
    if expect_from != info["total_frames"] or len(eps) != info["total_episodes"]:
        errors.append("episode table disagrees with info totals")

    files = sorted({(e["data/chunk_index"], e["data/file_index"]) for e in eps})
    tables = []
    for c, f in files:
        path = root / info["data_path"].format(chunk_index=c, file_index=f)
        t = pq.read_table(path)
        tables.append(t)
        hf = json.loads(t.schema.metadata[b"huggingface"])["info"]["features"]
        for k, ft in feats.items():
            if ft["dtype"] == "video":
                continue
            if k not in t.column_names:
                errors.append(f"{path}: column {k} missing")
                continue
            typ = t.schema.field(k).type
            if ft["dtype"] == "image":
                ok = pa.types.is_struct(typ) and {typ.field(i).name for i in range(typ.num_fields)} == {"bytes", "path"}
                ok = ok and hf.get(k, {}).get("_type") == "Image"
            elif ft["shape"] == [1]:
                ok = str(typ) == {"float32": "float", "int64": "int64", "float64": "double"}.get(ft["dtype"], ft["dtype"])
            else:
                ok = pa.types.is_fixed_size_list(typ) and typ.list_size == ft["shape"][0]
                ok = ok and hf.get(k, {}).get("length") == ft["shape"][0]
            if not ok:
                errors.append(f"{path}: column {k} has type {typ}, feature {ft}")
    data = pa.concat_tables(tables)
    if data.num_rows != info["total_frames"]:
        errors.append(f"data has {data.num_rows} rows, info says {info['total_frames']}")
    if data.column("index").to_pylist() != list(range(data.num_rows)):
        errors.append("index column is not 0..n-1")
    ep_col = np.asarray(data.column("episode_index").to_pylist())
    for e in eps:
        seg = ep_col[e["dataset_from_index"]:e["dataset_to_index"]]
        if not np.all(seg == e["episode_index"]):
            errors.append(f"episode {e['episode_index']} rows misplaced")

    images = {}
    for k, ft in feats.items():
        if ft["dtype"] != "image":
            continue
        from PIL import Image

        col = data.column(k).to_pylist()
        arrs = [np.asarray(Image.open(io.BytesIO(v["bytes"])).convert("RGB")) for v in col]
        if any(list(a.shape) != ft["shape"] for a in arrs):
            errors.append(f"image {k} shape differs from {ft['shape']}")
        images[k] = {"mean": float(np.mean(arrs)), "first_pixel": arrs[0][0, 0].tolist()}

    tasks = pq.read_table(root / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata.get(b"pandas", b"{}"))
    if pandas_meta.get("index_columns") != ["__index_level_0__"]:
        errors.append("tasks.parquet lacks the pandas index __index_level_0__")
    task_rows = tasks.to_pylist()
    if [t["task_index"] for t in task_rows] != list(range(len(task_rows))) or len(task_rows) != info["total_tasks"]:
        errors.append("task_index is not 0..total_tasks-1")

    stats = json.loads((root / "meta/stats.json").read_text())
    for k, ft in feats.items():
        if ft["dtype"] != "video" and not all(s in stats.get(k, {}) for s in ["min", "max", "mean", "std", "count"]):
            errors.append(f"stats.json lacks statistics of {k}")

    act = np.stack(data.column("action").to_numpy(zero_copy_only=False))
    report = {
        "ok": not errors,
        "errors": errors,
        "episodes": len(eps),
        "frames": data.num_rows,
        "tasks": [t["__index_level_0__"] for t in task_rows],
        "episode_tasks": [e["tasks"] for e in eps],
        "first_action": act[0].tolist(),
        "action_sum": act.astype(np.float64).sum(axis=0).tolist(),
        "action_mean_stats": stats["action"]["mean"],
        "images": images,
    }
    json.dump(report, sys.stdout)
    print()
    return 0 if not errors else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
