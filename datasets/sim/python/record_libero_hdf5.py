#!/usr/bin/env python3
"""Records rollouts in the LIBERO simulator as LIBERO's own HDF5 demonstration files (h5py),
for tests of `stellar run` on LIBERO data: one `<task>_demo.hdf5` per task in LIBERO's layout
(`data/demo_i/{actions, obs/{agentview_rgb, eye_in_hand_rgb, ee_states, gripper_states,
joint_states}, states, rewards, dones}`, `data` attributes `problem_info`, `env_args`,
`bddl_file_name`), the observations as robosuite gives them (images upside down, end effector
as position + quat2axisangle, as LIBERO's create_dataset.py stores them), not as the backend
converts them, so a test can check that importing the file and resetting the backend agree.

Usage: record_libero_hdf5.py OUT_DIR --task NAME [--task NAME ...] [--demos 2] [--steps 12]
       [--size 64]

Demo i of a task starts from init state i. Runs in LIBERO's environment
(scripts/libero-env.sh), which has h5py.
"""

import argparse
import json
import os
import sys

import h5py
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from libero_backend import LiberoBackend  # noqa: E402


def raw_obs(backend):
    env = backend._envs[backend._current]
    return env.env._get_observations(), env


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("out")
    p.add_argument("--task", action="append", required=True)
    p.add_argument("--demos", type=int, default=2)
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--size", type=int, default=64)
    args = p.parse_args()
    from robosuite.utils.transform_utils import quat2axisangle

    b = LiberoBackend()
    b.configure(["image", "wrist_image"], [args.size, args.size])
    os.makedirs(args.out, exist_ok=True)
    for task in args.task:
        name = b._resolve(task)
        suite, _, bare = name.partition("/")
        path = os.path.join(args.out, f"{bare}_demo.hdf5")
        with h5py.File(path, "w") as f:
            data = f.create_group("data")
            for i in range(args.demos):
                b.reset(name, config={"init_state": i})
                obs, env = raw_obs(b)
                rec = {k: [] for k in ["agentview_rgb", "eye_in_hand_rgb", "ee_states", "gripper_states", "joint_states"]}
                actions, states, rewards, dones = [], [], [], []
                for t in range(args.steps):
                    rec["agentview_rgb"].append(obs["agentview_image"])
                    rec["eye_in_hand_rgb"].append(obs["robot0_eye_in_hand_image"])
                    quat = np.array(obs["robot0_eef_quat"], dtype=np.float64)
                    rec["ee_states"].append(np.hstack((obs["robot0_eef_pos"], quat2axisangle(quat))))
                    rec["gripper_states"].append(obs["robot0_gripper_qpos"])
                    rec["joint_states"].append(obs["robot0_joint_pos"])
                    states.append(env.get_sim_state())
                    phase = 0.5 * (t + i)
                    a = np.array([0.3 * np.sin(phase), 0.3 * np.cos(phase), -0.2, 0, 0, 0, -1.0])
                    actions.append(a)
                    _, _, reward, success, _ = b.step(list(a))
                    rewards.append(reward)
                    dones.append(int(success or t == args.steps - 1))
                    obs, env = raw_obs(b)
                g = data.create_group(f"demo_{i}")
                g.attrs["num_samples"] = args.steps
                g.attrs["init_state"] = i
                o = g.create_group("obs")
                for k, v in rec.items():
                    o.create_dataset(k, data=np.stack(v))
                g.create_dataset("actions", data=np.stack(actions))
                g.create_dataset("states", data=np.stack(states))
                g.create_dataset("rewards", data=np.asarray(rewards, dtype=np.float64))
                g.create_dataset("dones", data=np.asarray(dones, dtype=np.uint8))
            instruction = next(t for n, t, _, _ in b._order if n == name)
            data.attrs["problem_info"] = json.dumps(
                {"problem_name": "libero", "domain_name": "robosuite", "language_instruction": instruction}
            )
            data.attrs["env_args"] = json.dumps(
                {"type": 1, "env_name": bare, "env_kwargs": {"control_freq": 20}}
            )
            data.attrs["bddl_file_name"] = f"libero/libero/bddl_files/{suite}/{bare}.bddl"
            data.attrs["macros_image_convention"] = "opengl"
            data.attrs["num_demos"] = args.demos
            data.attrs["total"] = args.demos * args.steps
        print(path)
    b.close()


if __name__ == "__main__":
    main()
