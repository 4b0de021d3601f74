#!/usr/bin/env python3
"""Writes the fixtures of `examples/bench_readers.rs` with h5py: the LIBERO, robomimic and
AgiBot World layouts of `write_fixtures.py` (same writers, same scripted motions), sized for
timing rather than for the tests' checks:

- `libero/`: the two LIBERO tasks, DEMOS demonstrations of the first and DEMOS // 3 of the
  second, FRAMES to FRAMES + 4 frames each, two IMAGE x IMAGE cameras stored raw (contiguous,
  uncompressed, as LIBERO's `create_dataset.py` writes them);
- `robomimic/`: one robomimic file of DEMOS demonstrations of FRAMES frames, two 84x84 cameras
  in `obs/` and `next_obs/`, gzip-compressed as robomimic's `--compress` writes them;
- `agibot/`: AgiBot World's proprio_stats files, 2 tasks of DEMOS episodes of 3 * FRAMES
  frames (no videos: the benchmark reads proprioception only).

Usage: python write_bench_fixtures.py OUT [--demos N] [--frames T] [--image-size S]
"""

import argparse
import os

import numpy as np

import write_fixtures as wf


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--demos", type=int, default=30)
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--image-size", type=int, default=128)
    args = p.parse_args()
    rng = np.random.default_rng(24)
    libero_dir = os.path.join(args.out, "libero")
    os.makedirs(libero_dir, exist_ok=True)
    lengths = [args.frames + k for k in (0, 3, 1, 4, 2)]
    for k, task in enumerate(wf.LIBERO_TASKS):
        demos = args.demos if k == 0 else max(4, args.demos // 3)
        wf.write_libero(os.path.join(libero_dir, f"{task[0]}_demo.hdf5"), task, rng, demos, lengths, args.image_size)
    robomimic_dir = os.path.join(args.out, "robomimic")
    os.makedirs(robomimic_dir, exist_ok=True)
    wf.write_robomimic(os.path.join(robomimic_dir, "lift_image.hdf5"), rng, args.demos, args.frames, 84)
    # write_agibot writes the episodes its task table lists: list more of them.
    wf.AGIBOT_TASKS = [
        (task_id, name, scene, [first + 10 * e for e in range(args.demos)])
        for task_id, name, scene, (first, *_) in wf.AGIBOT_TASKS
    ]
    wf.write_agibot(os.path.join(args.out, "agibot"), rng, 3 * args.frames)


if __name__ == "__main__":
    main()
