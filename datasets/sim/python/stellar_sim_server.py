#!/usr/bin/env python3
"""Stellar's environment server: one long-lived simulator process speaking the versioned
protocol described in datasets/sim/PROTOCOL.md over its stdin/stdout.

Usage: stellar_sim_server.py [--backend metaworld|libero]

The LIBERO backend runs in its own Python environment (scripts/libero-env.sh).

stdout carries protocol frames only: at start-up the real stdout is kept for the protocol and
file descriptor 1 is pointed at stderr, so prints from simulators land in the log instead of
corrupting frames.
"""

import argparse
import json
import os
import struct
import sys
import traceback

PROTOCOL_VERSION = 1
SERVER_NAME = "stellar-sim"
MAX_HEADER = 64 << 20


def _take_stdout():
    proto = os.fdopen(os.dup(1), "wb", buffering=0)
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    return proto


class Channel:
    """Length-prefixed frames: u32-LE header length, JSON header, then the blobs whose byte
    lengths the header lists under "blobs"."""

    def __init__(self, inp, out):
        self.inp = inp
        self.out = out

    def _read_exact(self, n):
        chunks = []
        while n > 0:
            b = self.inp.read(n)
            if not b:
                return None
            chunks.append(b)
            n -= len(b)
        return b"".join(chunks)

    def read(self):
        """Returns (header dict or an error string, blobs) or None at end of input."""
        raw = self._read_exact(4)
        if raw is None:
            return None
        (n,) = struct.unpack("<I", raw)
        if n > MAX_HEADER:
            return f"header of {n} bytes exceeds {MAX_HEADER}", []
        body = self._read_exact(n)
        if body is None:
            return None
        try:
            header = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            return f"header is not JSON: {e}", []
        if not isinstance(header, dict):
            return "header is not a JSON object", []
        blobs = []
        for size in header.get("blobs", []):
            b = self._read_exact(int(size))
            if b is None:
                return None
            blobs.append(b)
        return header, blobs

    def write(self, header, blobs=()):
        blobs = list(blobs)
        header["blobs"] = [len(b) for b in blobs]
        body = json.dumps(header, separators=(",", ":")).encode("utf-8")
        self.out.write(struct.pack("<I", len(body)) + body + b"".join(blobs))
        self.out.flush()


class Server:
    def __init__(self, backend, channel):
        self.backend = backend
        self.ch = channel
        self.blobs = []

    # Observations: state inline as JSON numbers, images as blobs referenced by index.
    def _obs(self, state, images):
        imgs = {}
        for cam, img in images.items():
            imgs[cam] = {"shape": list(img.shape), "blob": len(self.blobs)}
            self.blobs.append(img.tobytes())
        return {"state": state, "images": imgs}

    def op_hello(self, req):
        want = req.get("protocol", PROTOCOL_VERSION)
        if want != PROTOCOL_VERSION:
            raise BackendError("version", f"client speaks protocol {want}, server {PROTOCOL_VERSION}")
        d = self.backend.describe()
        d.update({"protocol": PROTOCOL_VERSION, "server": SERVER_NAME, "backend": self.backend.name})
        return d

    def op_configure(self, req):
        self.backend.configure(req.get("cameras", []), req.get("image_size", [64, 64]))
        return {}

    def op_reset(self, req):
        task = req.get("task")
        if not isinstance(task, str):
            raise BackendError("bad_request", "reset needs a string 'task'")
        state, images, cfg = self.backend.reset(task, req.get("seed"), req.get("config"))
        return {"observation": self._obs(state, images), "config": cfg}

    def _actions(self, req):
        acts = req.get("actions")
        if not isinstance(acts, list) or not acts or not all(isinstance(a, list) for a in acts):
            raise BackendError("bad_request", "step needs 'actions': a non-empty list of action lists")
        return acts

    def op_step(self, req):
        acts = self._actions(req)
        executed = 0
        for a in acts:
            state, images, reward, success, done = self.backend.step(a)
            executed += 1
            if success or done:
                break
        return {
            "observation": self._obs(state, images),
            "reward": reward,
            "success": success,
            "done": done,
            "executed": executed,
            "episode_step": self.backend._steps,
        }

    def op_expert(self, req):
        """Run the scripted expert from the current state until success (when
        stop_on_success) or done or max_steps; return every frame as packed blobs."""
        import numpy as np

        max_steps = int(req.get("max_steps", 500))
        stop = bool(req.get("stop_on_success", True))
        states, actions, rewards, frames = [], [], [], {}
        state, images = self.backend._last_state_images()
        success = False
        for _ in range(max_steps):
            # float32 actions are what the dataset stores: step with exactly those.
            a = [float(x) for x in np.asarray(self.backend.expert_action(), dtype=np.float32)]
            states.append(state)
            actions.append(a)
            for cam, img in images.items():
                frames.setdefault(cam, []).append(img)
            state, images, reward, success, done = self.backend.step(a)
            rewards.append(reward)
            if (success and stop) or done:
                break
        n = len(actions)
        self.blobs.append(np.asarray(states, dtype=np.float32).tobytes())
        self.blobs.append(np.asarray(actions, dtype=np.float32).tobytes())
        cams = {}
        for cam, imgs in frames.items():
            cams[cam] = {"shape": [n] + list(imgs[0].shape), "blob": len(self.blobs)}
            self.blobs.append(np.stack(imgs).tobytes())
        return {
            "steps": n,
            "success": bool(success),
            "states": {"shape": [n, len(states[0]) if n else 0], "blob": 0},
            "actions": {"shape": [n, len(actions[0]) if n else 0], "blob": 1},
            "images": cams,
            "rewards": rewards,
            "final_observation": self._obs(state, images),
        }

    def serve(self):
        while True:
            msg = self.ch.read()
            if msg is None:
                return 0  # client went away: exit quietly
            req, _blobs = msg
            self.blobs = []
            if isinstance(req, str):
                self.ch.write({"id": None, "ok": False, "error": {"kind": "bad_frame", "message": req}})
                continue
            rid, op = req.get("id"), req.get("op")
            if op == "shutdown":
                self.backend.close()
                self.ch.write({"id": rid, "ok": True})
                return 0
            handler = getattr(self, f"op_{op}", None) if isinstance(op, str) else None
            try:
                if handler is None:
                    raise BackendError("unknown_op", f"unknown op {op!r}")
                reply = handler(req)
                reply.update({"id": rid, "ok": True})
                self.ch.write(reply, self.blobs)
            except BackendError as e:
                self.ch.write({"id": rid, "ok": False, "error": {"kind": e.kind, "message": str(e)}})
            except Exception as e:  # noqa: BLE001 (a failed request must not kill the server)
                traceback.print_exc(file=sys.stderr)
                self.ch.write(
                    {"id": rid, "ok": False, "error": {"kind": "internal", "message": f"{type(e).__name__}: {e}"}}
                )


def main():
    proto_out = _take_stdout()
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--backend", default="metaworld", choices=["metaworld", "libero"])
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    global BackendError
    from backend import BackendError

    if args.backend == "metaworld":
        from metaworld_backend import MetaWorldBackend

        backend = MetaWorldBackend()
    else:
        from libero_backend import LiberoBackend

        backend = LiberoBackend()
    ch = Channel(sys.stdin.buffer, proto_out)
    return Server(backend, ch).serve()


BackendError = Exception  # replaced by backend.BackendError in main()

if __name__ == "__main__":
    sys.exit(main())
