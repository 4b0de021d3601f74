#!/usr/bin/env python3
"""Writes the checked-in LeRobot v3.0 sample with an AV1 camera
(`datasets/lerobot/tests/data/video_sample/`) with LeRobot's own writer (`lerobot==0.4.4`,
`LeRobotDataset.create` / `add_frame` / `save_episode` / `finalize`), which encodes each
episode with PyAV at LeRobot's settings (libsvtav1, yuv420p, g=2, crf=30, preset 12) and
concatenates the episodes into one chunk file, `videos/observation.images.front/chunk-000/
file-000.mp4`, recording each episode's `from_timestamp` / `to_timestamp`.

Run with the python of `scripts/lerobot-env.sh`:

    $(scripts/lerobot-env.sh) datasets/lerobot/python/write_video_sample.py OUT_DIR

The frames are a closed-form pattern (`pattern` below; `stellar_video::pattern::pattern`
computes the same) that changes a lot from one frame to the next: three triangle-wave
gradients moving by 12, 7 and 20 levels a frame.
`OUT_DIR/../video_sample_expected.json` records the SHA-256 of every source frame, so the
Rust side can check that its copy of the pattern is the one that was encoded.
"""

import hashlib
import json
import math
import os
import shutil
import sys
import tempfile

import numpy as np

FPS = 15
SIZE = 64
CAMERA = "observation.images.front"
# (task, frames) per episode: different lengths, two tasks, all in one video file.
EPISODES = [("push the block", 20), ("push the block", 24), ("open the drawer", 16)]


def tri(v):
    v = v % 512
    return np.where(v < 256, v, 511 - v)


def pattern(ep, t, size=SIZE):
    """Frame `t` of episode `ep`: uint8 HWC RGB."""
    y, x = np.mgrid[0:size, 0:size]
    r = tri(4 * x + 12 * t + 50 * ep)
    g = tri(4 * y + 7 * t + 30 * ep)
    b = tri(3 * (x + y) + 20 * t + 90 * ep)
    return np.stack([r, g, b], axis=-1).astype(np.uint8)


def state(ep, t, n):
    return np.array(
        [math.sin(0.2 * t + ep), math.cos(0.15 * t), t / n, float(ep)], dtype=np.float32
    )


def main(out):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = os.path.abspath(out)
    if os.path.exists(out):
        shutil.rmtree(out)
    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": ["s0", "s1", "s2", "s3"]},
        "action": {"dtype": "float32", "shape": (3,), "names": ["a0", "a1", "a2"]},
        CAMERA: {"dtype": "video", "shape": (SIZE, SIZE, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create(
        "stellar/video_sample", fps=FPS, features=features, root=out, robot_type="synthetic",
        use_videos=True, vcodec="libsvtav1",
    )
    hashes = []
    for ep, (task, n) in enumerate(EPISODES):
        frames = []
        for t in range(n):
            img = pattern(ep, t)
            frames.append(hashlib.sha256(img.tobytes()).hexdigest())
            s, s_next = state(ep, t, n), state(ep, t + 1, n)
            ds.add_frame({
                "observation.state": s,
                "action": (s_next - s)[:3],
                CAMERA: img,
                "task": task,
            })
        ds.save_episode()
        hashes.append(frames)
    ds.finalize()
    # LeRobot leaves its temporary PNGs' folder; it is not part of the dataset.
    shutil.rmtree(os.path.join(out, "images"), ignore_errors=True)
    expected = {
        "fps": FPS,
        "size": SIZE,
        "camera": CAMERA,
        "episodes": [{"task": t, "length": n} for t, n in EPISODES],
        "frame_sha256": hashes,
    }
    with open(os.path.join(os.path.dirname(out), "video_sample_expected.json"), "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    with tempfile.TemporaryDirectory(prefix="stellar-video-sample-") as cache:
        # Keep Hugging Face's caches out of the user's home and off the network.
        os.environ["HF_HOME"] = cache
        os.environ["HF_HUB_OFFLINE"] = "1"
        main(sys.argv[1])
