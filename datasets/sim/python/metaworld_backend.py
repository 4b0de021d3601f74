"""Meta-World 3.1.1 backend: single-task environments, reproducible resets, fast 64x64 rendering.

Facts used (measured, see docs/BENCHMARKS.md):
- reproducible episodes: draw a configuration with one unfrozen reset, then freeze the random
  vector, restore it and reset again; replaying recorded actions then matches;
- fast software rendering: `model.vis.quality.offsamples = 0` before creating the renderer and
  the shadow/reflection scene flags off (~10 ms per 64x64 frame);
- the corner* cameras come out rotated 180 degrees: fixed with img[::-1, ::-1].
"""

import numpy as np

from backend import Backend, BackendError
from metaworld_tasks import CW10, INSTRUCTIONS

CAMERAS = ["topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV"]


class MetaWorldBackend(Backend):
    name = "metaworld"

    def __init__(self):
        import metaworld  # noqa: F401  (fail early, at server start, if the package is missing)
        import metaworld.env_dict

        self._mw = metaworld
        self._names = list(metaworld.env_dict.ALL_V3_ENVIRONMENTS.keys())
        self._order = CW10 + sorted(n for n in self._names if n not in CW10)
        self._envs = {}  # task -> (env, policy, renderer or None)
        self._cameras = []
        self._size = (64, 64)
        self._current = None
        self._steps = 0
        self._last_obs = None

    def describe(self):
        env, _, _ = self._env(CW10[0])
        return {
            "backend_version": _version(),
            "tasks": [
                {"name": n, "instruction": INSTRUCTIONS.get(n, n), "index": i}
                for i, n in enumerate(self._order)
            ],
            "state_dim": int(env.observation_space.shape[0]),
            "action_dim": int(env.action_space.shape[0]),
            "max_steps": int(env.max_path_length),
            "fps": float(round(1.0 / env.dt, 6)),
            "available_cameras": CAMERAS,
        }

    def configure(self, cameras, image_size):
        bad = [c for c in cameras if c not in CAMERAS]
        if bad:
            raise BackendError("bad_request", f"unknown cameras {bad}; available: {CAMERAS}")
        h, w = int(image_size[0]), int(image_size[1])
        if not (8 <= h <= 1024 and 8 <= w <= 1024):
            raise BackendError("bad_request", f"image_size {image_size} outside 8..1024")
        self._cameras = list(cameras)
        self._size = (h, w)
        # Renderers are sized at creation: drop them so they are rebuilt at the new size.
        for task, (env, pol, r) in list(self._envs.items()):
            if r is not None:
                r.close()
            self._envs[task] = (env, pol, None)

    def _env(self, task):
        if task not in self._names:
            raise BackendError("unknown_task", f"unknown Meta-World task {task!r}")
        if task not in self._envs:
            from metaworld.policies import ENV_POLICY_MAP

            mt1 = self._mw.MT1(task, seed=0)
            env = mt1.train_classes[task]()
            env.set_task(mt1.train_tasks[0])
            self._envs[task] = (env, ENV_POLICY_MAP[task](), None)
        return self._envs[task]

    def _renderer(self, task):
        env, pol, r = self._envs[task]
        if r is None and self._cameras:
            import mujoco

            env.model.vis.quality.offsamples = 0
            r = mujoco.Renderer(env.model, self._size[0], self._size[1])
            r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
            r.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
            self._envs[task] = (env, pol, r)
        return r

    def _images(self):
        if not self._cameras:
            return {}
        env, _, _ = self._envs[self._current]
        r = self._renderer(self._current)
        out = {}
        for cam in self._cameras:
            r.update_scene(env.data, camera=cam)
            img = r.render()
            if cam.startswith("corner"):
                img = img[::-1, ::-1]
            out[cam] = np.ascontiguousarray(img, dtype=np.uint8)
        return out

    def reset(self, task, seed=None, config=None):
        env, _, _ = self._env(task)
        if config is not None:
            try:
                # Exact hex floats first: a decimal may come back one ulp off from JSON
                # parsers that do not round-trip floats.
                if "rand_vec_hex" in config:
                    rand_vec = np.asarray([float.fromhex(x) for x in config["rand_vec_hex"]])
                else:
                    rand_vec = np.asarray(config["rand_vec"], dtype=np.float64)
            except (KeyError, TypeError, ValueError) as e:
                raise BackendError("bad_request", f"config needs a numeric 'rand_vec': {e}")
            if rand_vec.shape != env._last_rand_vec.shape:
                raise BackendError(
                    "bad_request",
                    f"rand_vec has shape {rand_vec.shape}, {task} needs {env._last_rand_vec.shape}",
                )
        else:
            if seed is None:
                raise BackendError("bad_request", "reset needs a seed or a config")
            # One unfrozen reset, drawing from the env's generator seeded here (reset's own
            # seed argument is ignored by Meta-World), draws the configuration...
            env.seed(int(seed))
            env.seeded_rand_vec = True
            env._freeze_rand_vec = False
            env.reset()
            rand_vec = np.array(env._last_rand_vec, dtype=np.float64)
        # ...and the real episode starts from the frozen copy, so it can be replayed.
        env._freeze_rand_vec = True
        env._last_rand_vec = rand_vec.copy()
        # Reset twice: some simulator state survives a reset (renders after a different
        # previous episode differed by a pixel), so the episode's own configuration is always
        # what precedes its real reset, whichever path (seed or config) got here.
        env.reset()
        obs, _ = env.reset()
        self._current = task
        self._steps = 0
        self._last_obs = obs
        cfg = {
            "rand_vec": [float(x) for x in rand_vec],
            "rand_vec_hex": [float(x).hex() for x in rand_vec],
        }
        if seed is not None and config is None:
            cfg["seed"] = int(seed)
        return _state(obs), self._images(), cfg

    def step(self, action):
        if self._current is None:
            raise BackendError("no_episode", "step before reset")
        env, _, _ = self._envs[self._current]
        if self._steps >= env.max_path_length:
            raise BackendError("episode_over", f"the episode already has {self._steps} steps")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != env.action_space.shape or not np.all(np.isfinite(a)):
            raise BackendError(
                "bad_request",
                f"action must be {env.action_space.shape[0]} finite numbers, got {list(action)[:8]}",
            )
        obs, reward, terminated, truncated, info = env.step(np.clip(a, -1.0, 1.0))
        self._steps += 1
        self._last_obs = obs
        success = bool(info.get("success", 0.0) > 0.5)
        done = bool(success or terminated or truncated or self._steps >= env.max_path_length)
        return _state(obs), self._images(), float(reward), success, done

    def _last_state_images(self):
        if self._current is None:
            raise BackendError("no_episode", "expert before reset")
        return _state(self._last_obs), self._images()

    def expert_action(self):
        if self._current is None:
            raise BackendError("no_episode", "expert before reset")
        _, pol, _ = self._envs[self._current]
        return [float(x) for x in np.clip(pol.get_action(self._last_obs), -1.0, 1.0)]

    def close(self):
        for env, _, r in self._envs.values():
            if r is not None:
                r.close()
            env.close()
        self._envs.clear()


def _state(obs):
    return [float(x) for x in np.asarray(obs, dtype=np.float32)]


def _version():
    try:
        from importlib.metadata import version

        return version("metaworld")
    except Exception:  # noqa: BLE001 (metadata lookup is best effort)
        return "unknown"
