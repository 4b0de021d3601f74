#!/usr/bin/env python3
"""Times PyAV decoding every frame of a video file to RGB arrays, as LeRobot's `pyav` video
backend does (`frame.to_ndarray(format="rgb24")`), for `examples/bench_video.rs`, which runs
it beside Stellar's decoder on the same file. Run with the python of `scripts/lerobot-env.sh`
(lerobot's PyAV).

Usage: bench_pyav.py FILE REPEATS  -> one JSON line: frames, seconds (best of REPEATS), fps,
the decoder and its threading.
"""

import json
import sys
import time

import av


def decode(path):
    with av.open(path) as f:
        s = f.streams.video[0]
        n = 0
        for frame in f.decode(s):
            frame.to_ndarray(format="rgb24")
            n += 1
        return n, s.codec_context.name, s.codec_context.thread_count, str(s.codec_context.thread_type)


def main(path, repeats):
    best, info = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        info = decode(path)
        best = min(best, time.perf_counter() - t)
    n, name, threads, kind = info
    print(json.dumps({
        "frames": n, "seconds": best, "fps": n / best, "decoder": name,
        "thread_count": threads, "thread_type": kind, "pyav": av.__version__,
    }))


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    main(sys.argv[1], int(sys.argv[2]))
