"""Writes HDF5 files in the LIBERO, robomimic and AgiBot World layouts with h5py, from
scripted motions, and beside them expected.json with the values written, for the tests of
stellar-hdf5 and of `stellar run` / `stellar import` on HDF5 data.

No LIBERO simulator or AgiBot robot is installed here, so the motions are synthetic (a scripted
end-effector path toward a goal, a gripper that closes half way, camera frames that change from
one step to the next); the layout, dtypes, attribute names and language attributes follow the
published files:

- LIBERO (`scripts/create_dataset.py` of LIBERO, and the attributes of its released
  `*_demo.hdf5` files): `data` attributes `env_name`, `problem_info` (JSON: `problem_name`,
  `domain_name`, `language_instruction`), `macros_image_convention` ("opengl"),
  `bddl_file_name`, `env_args` (JSON: `type`, `env_name`, `problem_name`, `bddl_file`,
  `env_kwargs`), `tag` ("libero-v1"), `num_demos`, `total`; per demo `actions (T, 7)`,
  `states (T, S)`, `robot_states (T, 9)` float64, `rewards`, `dones (T,)` uint8 (1 at the last
  step), `obs/{agentview_rgb, eye_in_hand_rgb} (T, 128, 128, 3)` uint8,
  `obs/{ee_pos (T, 3), ee_ori (T, 3), ee_states (T, 6), gripper_states (T, 2),
  joint_states (T, 7)}` float64, attributes `num_samples`, `model_file`, `init_state`.
- robomimic (its dataset documentation): `data@env_args` (JSON with `env_name`, `type`,
  `env_kwargs`), `data@total`, per demo `obs/*` and `next_obs/*`, `actions`, `states`,
  `rewards` float64, `dones` int64, attributes `num_samples`, `model_file`; images
  gzip-compressed as robomimic's `--compress` writes them; `mask/{train, valid}` filter keys.
- AgiBot World (`proprio_stats.h5` as released): `timestamp (N,)` int64 ns, `state/*` and
  `action/*` groups with (N, ...) float64 fields, unrecorded fields of shape (0,), sparse
  `action/*/index` int64; `task_info/task_<id>.json` lists the episodes with `task_name`,
  `init_scene_text`, `label_info.action_config`. Cameras: `observations/<task>/<episode>/videos/
  {head,hand_left,hand_right}_color.mp4`, H.264 at 30 frames per second encoded by the ffmpeg
  CLI from known frames (kept as raw RGB under `agibot_frames/` for the tests to compare).

Usage: python write_fixtures.py OUT [--demos N] [--frames T] [--image-size S]
"""

import argparse
import json
import os
import subprocess

import h5py
import numpy as np

LIBERO_TASKS = [
    (
        "KITCHEN_SCENE3_turn_on_the_stove_and_put_the_moka_pot_on_it",
        "libero_kitchen_tabletop_manipulation",
        "Libero_Kitchen_Tabletop_Manipulation",
        "turn on the stove and put the moka pot on it",
        47,
    ),
    (
        "LIVING_ROOM_SCENE2_put_both_the_alphabet_soup_and_the_tomato_sauce_in_the_basket",
        "libero_living_room_tabletop_manipulation",
        "Libero_Living_Room_Tabletop_Manipulation",
        "put both the alphabet soup and the tomato sauce in the basket",
        79,
    ),
]

# LIBERO-90's two "turn on the stove" scenes: one instruction, two tasks.
LIBERO_90_SHARED = [
    ("KITCHEN_SCENE3_turn_on_the_stove", "libero_kitchen_tabletop_manipulation",
     "Libero_Kitchen_Tabletop_Manipulation", "turn on the stove", 47),
    ("KITCHEN_SCENE9_turn_on_the_stove", "libero_kitchen_tabletop_manipulation",
     "Libero_Kitchen_Tabletop_Manipulation", "turn on the stove", 47),
]

# LIBERO-Goal files with the BDDL files' wording, as the published HDF5 files carry it
# (LIBERO's create_dataset.py writes the BDDL `(:language ...)` line, lower-cased by its
# parser, into data@problem_info), not the benchmark's "open the middle drawer of the cabinet".
LIBERO_GOAL_PUBLISHED = [
    ("open_the_middle_drawer_of_the_cabinet", "libero_tabletop_manipulation",
     "Libero_Tabletop_Manipulation", "open the middle layer of the drawer", 47),
    ("put_the_cream_cheese_in_the_bowl", "libero_tabletop_manipulation",
     "Libero_Tabletop_Manipulation", "put the cream cheese on the bowl", 47),
]

AGIBOT_TASKS = [
    (327, "Pickup items in the supermarket", "The robot is in front of the fruit stand.", [648642, 648649, 648650, 648660]),
    (352, "Clear the countertop waste", "The robot faces a kitchen counter.", [648544, 648564, 648570, 648571]),
]


def motion(rng, t, goal):
    """A scripted end-effector path: position eased toward goal, orientation drifting,
    gripper closing half way. Returns ee_pos (t,3), ee_ori (t,3), gripper (t,2), joints (t,7)."""
    start = rng.uniform(-0.2, 0.2, size=3) + np.array([0.0, 0.0, 1.0])
    s = (1 - np.cos(np.linspace(0, np.pi, t)))[:, None] / 2
    ee_pos = start + s * (goal - start)
    ee_ori = np.array([np.pi, 0.0, 0.0]) + 0.1 * np.sin(np.linspace(0, 2, t))[:, None] * rng.uniform(-1, 1, 3)
    closed = np.arange(t) >= t // 2
    grip = np.where(closed, 0.001, 0.039)
    gripper = np.stack([grip, -grip], axis=1)
    joints = np.cumsum(rng.normal(0, 0.01, size=(t, 7)), axis=0) + rng.uniform(-1, 1, 7)
    return ee_pos, ee_ori, gripper, joints, closed


def osc_actions(ee_pos, ee_ori, closed):
    """OSC_POSE delta actions in [-1, 1] (output range 0.05 m, 0.5 rad), gripper -1 open / 1 closed."""
    dpos = np.diff(ee_pos, axis=0, append=ee_pos[-1:]) / 0.05
    dori = np.diff(ee_ori, axis=0, append=ee_ori[-1:]) / 0.5
    grip = np.where(closed, 1.0, -1.0)[:, None]
    return np.clip(np.concatenate([dpos, dori, grip], axis=1), -1.0, 1.0)


def frames(rng, t, size, phase):
    """Camera frames that change every step: a gradient, a moving square, noise."""
    yy, xx = np.mgrid[0:size, 0:size]
    out = np.empty((t, size, size, 3), dtype=np.uint8)
    base = rng.integers(0, 64, size=(size, size, 3))
    for i in range(t):
        img = base.copy()
        img[..., 0] += (yy * 2 + i * 5 + phase) % 128
        img[..., 1] += (xx * 3 + i * 7) % 128
        img[..., 2] += ((xx + yy + i * 11) % 64).astype(np.int64)
        y0 = (i * 3 + phase) % (size - 8)
        img[y0:y0 + 8, y0:y0 + 8, :] = 250
        out[i] = img.astype(np.uint8)
    return out


def pixel_samples(images):
    """Per frame: the byte sum and a few raw pixels [y, x, [r, g, b]] (as stored, unrotated)."""
    t, h, w, _ = images.shape
    pts = [(0, 0), (0, w - 1), (h - 1, 0), (h // 2, w // 3), (h - 1, w - 1)]
    return [
        {
            "sum": int(images[i].astype(np.uint64).sum()),
            "pixels": [[y, x, images[i, y, x].tolist()] for (y, x) in pts],
        }
        for i in range(t)
    ]


def libero_env_args(env_name, problem_name, bddl, size):
    return {
        "type": 1,
        "env_name": env_name,
        "problem_name": problem_name,
        "bddl_file": bddl,
        "env_kwargs": {
            "robots": ["Panda"],
            "controller_configs": {
                "type": "OSC_POSE",
                "input_max": 1,
                "input_min": -1,
                "output_max": [0.05, 0.05, 0.05, 0.5, 0.5, 0.5],
                "output_min": [-0.05, -0.05, -0.05, -0.5, -0.5, -0.5],
                "kp": 150,
                "damping_ratio": 1,
                "control_delta": True,
                "uncouple_pos_ori": True,
                "interpolation": None,
                "ramp_ratio": 0.2,
            },
            "bddl_file_name": bddl,
            "has_renderer": False,
            "has_offscreen_renderer": True,
            "ignore_done": True,
            "use_camera_obs": True,
            "camera_depths": False,
            "camera_names": ["robot0_eye_in_hand", "agentview"],
            "reward_shaping": True,
            "control_freq": 20,
            "camera_heights": size,
            "camera_widths": size,
            "camera_segmentations": None,
        },
    }


def write_libero(path, task, rng, demos, lengths, size, faults=(), suite="libero_10", bddl_attr=True):
    """One LIBERO task file; returns the expected episodes. The BDDL file lies in the folder of
    `suite`; `bddl_attr=False` leaves out `data@bddl_file_name` (the name then comes from
    `env_args.bddl_file`)."""
    stem, problem, env_name, instruction, sdim = task
    bddl = f"chiliocosm/bddl_files/{suite}/{stem}.bddl"
    expected = []
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        grp.attrs["env_name"] = env_name
        grp.attrs["problem_info"] = json.dumps(
            {"problem_name": problem, "domain_name": "robosuite", "language_instruction": instruction}
        )
        grp.attrs["macros_image_convention"] = "opengl"
        if bddl_attr:
            grp.attrs["bddl_file_name"] = bddl
        grp.attrs["env_args"] = json.dumps(libero_env_args(env_name, problem, bddl, size))
        grp.attrs["tag"] = "libero-v1"
        total = 0
        for i in range(demos):
            t = lengths[i % len(lengths)]
            goal = rng.uniform(-0.3, 0.3, size=3) + np.array([0.0, 0.0, 0.9])
            ee_pos, ee_ori, gripper, joints, closed = motion(rng, t, goal)
            actions = osc_actions(ee_pos, ee_ori, closed)
            ee_states = np.hstack([ee_pos, ee_ori])
            states = np.hstack([np.zeros((t, 1)), rng.normal(size=(t, sdim - 1))])
            quat = np.tile([1.0, 0.0, 0.0, 0.0], (t, 1))
            robot_states = np.hstack([gripper, ee_pos, quat])
            agent = frames(rng, t, size, phase=i)
            wrist = frames(rng, t, size, phase=3 * i + 1)
            dones = np.zeros(t, dtype=np.uint8)
            dones[-1] = 1
            rewards = np.zeros(t, dtype=np.uint8)
            rewards[-1] = 1
            if "nan" in faults and i == 1:
                actions[2, 3] = np.nan
            ep = grp.create_group(f"demo_{i}")
            obs = ep.create_group("obs")
            obs.create_dataset("gripper_states", data=gripper)
            obs.create_dataset("joint_states", data=joints)
            if "short_state" in faults and i == 1:
                obs.create_dataset("ee_states", data=ee_states[:-1])
            else:
                obs.create_dataset("ee_states", data=ee_states)
            obs.create_dataset("ee_pos", data=ee_pos)
            obs.create_dataset("ee_ori", data=ee_ori)
            obs.create_dataset("agentview_rgb", data=agent)
            obs.create_dataset("eye_in_hand_rgb", data=wrist)
            if "missing_key" in faults and i == 1:
                del obs["gripper_states"]
            ep.create_dataset("actions", data=actions)
            ep.create_dataset("states", data=states)
            ep.create_dataset("robot_states", data=robot_states)
            ep.create_dataset("rewards", data=rewards)
            ep.create_dataset("dones", data=dones)
            ep.attrs["num_samples"] = t
            ep.attrs["model_file"] = f"<mujoco model=\"{problem}\"><!-- scripted fixture --></mujoco>"
            ep.attrs["init_state"] = states[0]
            total += t
            expected.append(
                {
                    "group": f"data/demo_{i}",
                    "frames": t,
                    "actions": actions.tolist(),
                    "state": np.hstack([ee_states, gripper]).tolist(),
                    "cameras": {"image": pixel_samples(agent), "wrist_image": pixel_samples(wrist)},
                }
            )
        grp.attrs["num_demos"] = demos
        grp.attrs["total"] = total
    return {"file": os.path.basename(path), "instruction": instruction, "name": f"{suite}/{stem}", "episodes": expected}


def write_robomimic(path, rng, demos, t, size, languages=None):
    expected = []
    with h5py.File(path, "w") as f:
        grp = f.create_group("data")
        env_args = {
            "env_name": "Lift",
            "type": 1,
            "env_kwargs": {
                "has_renderer": False,
                "has_offscreen_renderer": True,
                "ignore_done": True,
                "use_object_obs": True,
                "use_camera_obs": True,
                "control_freq": 20,
                "controller_configs": {"type": "OSC_POSE", "control_delta": True},
                "robots": ["Panda"],
                "camera_names": ["agentview", "robot0_eye_in_hand"],
                "camera_heights": size,
                "camera_widths": size,
                "reward_shaping": False,
            },
        }
        grp.attrs["env_args"] = json.dumps(env_args)
        total = 0
        names = []
        for i in range(demos):
            goal = rng.uniform(-0.2, 0.2, size=3) + np.array([0.0, 0.0, 0.85])
            ee_pos, ee_ori, gripper, joints, closed = motion(rng, t, goal)
            actions = osc_actions(ee_pos, ee_ori, closed)
            quat = np.stack([np.cos(ee_ori[:, 0] / 2), np.sin(ee_ori[:, 0] / 2), np.zeros(t), np.zeros(t)], axis=1)
            agent = frames(rng, t, size, phase=5 * i)
            wrist = frames(rng, t, size, phase=7 * i + 2)
            ep = grp.create_group(f"demo_{i}")
            for sub in ("obs", "next_obs"):
                o = ep.create_group(sub)
                shift = 0 if sub == "obs" else 1
                idx = np.minimum(np.arange(t) + shift, t - 1)
                o.create_dataset("robot0_eef_pos", data=ee_pos[idx])
                o.create_dataset("robot0_eef_quat", data=quat[idx])
                o.create_dataset("robot0_gripper_qpos", data=gripper[idx])
                o.create_dataset("robot0_joint_pos", data=joints[idx])
                o.create_dataset("object", data=rng.normal(size=(t, 10)))
                o.create_dataset("agentview_image", data=agent[idx], compression="gzip")
                o.create_dataset("robot0_eye_in_hand_image", data=wrist[idx], compression="gzip")
            rewards = np.zeros(t)
            rewards[-1] = 1.0
            dones = np.zeros(t, dtype=np.int64)
            dones[-1] = 1
            ep.create_dataset("actions", data=actions)
            ep.create_dataset("states", data=rng.normal(size=(t, 32)))
            ep.create_dataset("rewards", data=rewards)
            ep.create_dataset("dones", data=dones)
            ep.attrs["num_samples"] = t
            ep.attrs["model_file"] = "<mujoco model=\"lift\"/>"
            if languages:
                ep.attrs["language_instruction"] = languages[i % len(languages)]
            total += t
            names.append(f"demo_{i}")
            expected.append(
                {
                    "group": f"data/demo_{i}",
                    "frames": t,
                    "actions": actions.tolist(),
                    "state": np.hstack([ee_pos, quat, gripper]).tolist(),
                    "cameras": {"agentview": pixel_samples(agent), "robot0_eye_in_hand": pixel_samples(wrist)},
                }
            )
        grp.attrs["total"] = total
        mask = f.create_group("mask")
        split = max(1, len(names) - 1)
        mask.create_dataset("train", data=np.array(names[:split], dtype="S"))
        mask.create_dataset("valid", data=np.array(names[split:], dtype="S"))
    for i, e in enumerate(expected):
        e["instruction"] = languages[i % len(languages)] if languages else "Lift"
    return {"file": os.path.basename(path), "instruction": "Lift", "name": "Lift", "episodes": expected}


def empty(group, name):
    group.create_dataset(name, shape=(0,), dtype=np.float32)


def write_agibot_episode(path, rng, n, sparse=False, faults=()):
    """One proprio_stats.h5; returns the expected state and action rows."""
    ts0 = 1_735_000_000_000_000_000 + int(rng.integers(0, 10**9))
    steps = np.full(n - 1, 33_333_333, dtype=np.int64) + rng.integers(-200_000, 200_000, size=n - 1)
    timestamp = np.concatenate([[ts0], ts0 + np.cumsum(steps)]).astype(np.int64)
    u = np.linspace(0, 1, n)[:, None]
    j0, j1 = rng.uniform(-1, 1, 14), rng.uniform(-1, 1, 14)
    joints = j0 + (j1 - j0) * (3 * u**2 - 2 * u**3)
    grip_state = np.hstack([np.clip(120 * (1 - 2 * u), 0, 120), np.clip(120 * (2 * u - 1), 0, 120)])
    grip_cmd = (grip_state < 60).astype(np.float64)
    end_pos = rng.normal(size=(n, 2, 3)) * 0.01 + np.array([[0.5, 0.3, 1.0], [0.5, -0.3, 1.0]])
    end_ori = np.tile([0.0, 0.0, 0.0, 1.0], (n, 2, 1))
    head = np.tile([0.0, 0.3], (n, 1))
    waist = np.tile([0.2, 0.3], (n, 1))
    cmd_joints = np.vstack([joints[1:], joints[-1:]])
    with h5py.File(path, "w") as f:
        f.create_dataset("timestamp", data=timestamp)
        st = f.create_group("state")
        g = st.create_group("effector")
        empty(g, "force")
        g.create_dataset("position", data=grip_state)
        g = st.create_group("end")
        for k in ("angular", "velocity", "wrench"):
            empty(g, k)
        g.create_dataset("orientation", data=end_ori)
        g.create_dataset("position", data=end_pos)
        g = st.create_group("head")
        empty(g, "effort")
        empty(g, "velocity")
        g.create_dataset("position", data=head)
        g = st.create_group("joint")
        g.create_dataset("current_value", data=joints + 0.001)
        empty(g, "effort")
        empty(g, "velocity")
        if "narrow_joints" in faults:
            g.create_dataset("position", data=joints[:, :13])
        else:
            g.create_dataset("position", data=joints)
        g = st.create_group("robot")
        for k in ("orientation", "orientation_drift", "position", "position_drift"):
            empty(g, k)
        g = st.create_group("waist")
        empty(g, "effort")
        empty(g, "velocity")
        g.create_dataset("position", data=waist)
        act = f.create_group("action")
        g = act.create_group("effector")
        empty(g, "force")
        g.create_dataset("index", data=np.arange(n, dtype=np.int64))
        if "no_gripper_action" not in faults:
            g.create_dataset("position", data=grip_cmd)
        g = act.create_group("end")
        g.create_dataset("index", data=np.arange(0, n, 2, dtype=np.int64))
        g.create_dataset("orientation", data=end_ori)
        g.create_dataset("position", data=end_pos)
        g = act.create_group("head")
        g.create_dataset("index", data=np.arange(n, dtype=np.int64))
        g.create_dataset("position", data=head)
        g = act.create_group("joint")
        empty(g, "effort")
        empty(g, "velocity")
        if sparse:
            # Commands at every third frame only, stored as (M, 14) beside their index.
            index = np.arange(0, n, 3, dtype=np.int64)
            g.create_dataset("index", data=index)
            g.create_dataset("position", data=cmd_joints[index])
            held = cmd_joints[index][np.searchsorted(index, np.arange(n), side="right") - 1]
        else:
            g.create_dataset("index", data=np.arange(0, n - 1, dtype=np.int64))
            g.create_dataset("position", data=cmd_joints)
            held = cmd_joints
        g = act.create_group("robot")
        for k in ("angular", "orientation", "position"):
            empty(g, k)
        g.create_dataset("index", data=np.arange(n, dtype=np.int64))
        g.create_dataset("velocity", data=np.zeros((n, 2)))
        g = act.create_group("waist")
        g.create_dataset("index", data=np.arange(n, dtype=np.int64))
        g.create_dataset("position", data=waist)
    return {
        "frames": n,
        "timestamps": ((timestamp - timestamp[0]) / 1e9).tolist(),
        "state": np.hstack([joints, grip_state]).tolist(),
        "actions": np.hstack([held, grip_cmd]).tolist(),
    }


AGIBOT_CAMERAS = ["head_color", "hand_left_color", "hand_right_color"]
AGIBOT_VIDEO_SIZE = (48, 64)  # height, width (even, for yuv420p)


def camera_frames(n, cam, seed):
    """Frames that differ from one to the next: a gradient with a square that moves."""
    h, w = AGIBOT_VIDEO_SIZE
    y, x = np.mgrid[0:h, 0:w]
    frames = np.empty((n, h, w, 3), np.uint8)
    for t in range(n):
        img = np.stack([x * 2 + 40 * cam, y * 3 + seed % 50, np.full_like(x, 60 + 50 * cam)], -1)
        x0, y0 = (t * 5) % (w - 12), (t * 3) % (h - 12)
        # Brighter by the same amount in every channel: a change of luma, not of colour, so
        # that 4:2:0 chroma subsampling does not blur the square's edges.
        img[y0:y0 + 12, x0:x0 + 12] += 45
        frames[t] = img.astype(np.uint8)
    return frames


def write_video(path, frames):
    """H.264 MP4 at 30 frames per second by the ffmpeg CLI (AgiBot World's cameras are MP4)."""
    n, h, w, _ = frames.shape
    subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{w}x{h}", "-r", "30",
         "-i", "-", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "10", "-g", "30", path],
        input=frames.tobytes(), check=True,
    )


def write_agibot(root, rng, frames_per_episode, faults=(), videos=False):
    """An AgiBot World folder; with `videos`, every episode's cameras as MP4 under observations/
    and the frames they hold as raw RGB under <root>_frames/ (the test's reference)."""
    expected = []
    os.makedirs(os.path.join(root, "task_info"), exist_ok=True)
    for task_id, name, scene, episodes in AGIBOT_TASKS:
        entries = []
        for k, ep in enumerate(episodes):
            d = os.path.join(root, "proprio_stats", str(task_id), str(ep))
            os.makedirs(d, exist_ok=True)
            n = frames_per_episode + 3 * k
            mine = faults if (task_id, k) == (352, 1) else ()
            e = write_agibot_episode(os.path.join(d, "proprio_stats.h5"), rng, n, sparse=(k == 2), faults=mine)
            e.update({"task_id": task_id, "episode_id": ep, "instruction": name, "path": f"proprio_stats/{task_id}/{ep}/proprio_stats.h5"})
            if videos:
                vdir = os.path.join(root, "observations", str(task_id), str(ep), "videos")
                fdir = os.path.join(root + "_frames", str(task_id), str(ep))
                os.makedirs(vdir, exist_ok=True)
                os.makedirs(fdir, exist_ok=True)
                e["cameras"] = {}
                for c, stem in enumerate(AGIBOT_CAMERAS):
                    frames = camera_frames(n, c, task_id + ep)
                    # The truncated-video fault: the camera stops 5 frames before the episode.
                    write_video(os.path.join(vdir, f"{stem}.mp4"), frames[:-5] if "short_video" in mine else frames)
                    raw = os.path.join(fdir, f"{stem}.rgb")
                    with open(raw, "wb") as fh:
                        fh.write(frames.tobytes())
                    e["cameras"][stem] = {"frames": raw, "height": AGIBOT_VIDEO_SIZE[0], "width": AGIBOT_VIDEO_SIZE[1]}
            expected.append(e)
            half = n // 2
            entries.append(
                {
                    "episode_id": ep,
                    "label_info": {
                        "action_config": [
                            {"start_frame": 0, "end_frame": half, "action_text": "Reach for the item.", "skill": "Pick"},
                            {"start_frame": half, "end_frame": n, "action_text": "Place the item.", "skill": "Place"},
                        ]
                    },
                    "task_name": name,
                    "init_scene_text": scene,
                }
            )
        # Listed out of order, as the released files are not sorted either.
        entries.reverse()
        with open(os.path.join(root, "task_info", f"task_{task_id}.json"), "w") as fh:
            json.dump(entries, fh, indent=4)
    return expected


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--demos", type=int, default=12)
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--image-size", type=int, default=128)
    args = p.parse_args()
    rng = np.random.default_rng(14)
    out = args.out
    libero_dir = os.path.join(out, "libero")
    os.makedirs(libero_dir, exist_ok=True)
    lengths = [args.frames + k for k in (0, 3, 1, 4, 2)]
    libero = [
        write_libero(os.path.join(libero_dir, f"{t[0]}_demo.hdf5"), t, rng, args.demos if k == 0 else max(4, args.demos // 3), lengths, args.image_size)
        for k, t in enumerate(LIBERO_TASKS)
    ]
    shared_dir = os.path.join(out, "libero_90_shared")
    os.makedirs(shared_dir, exist_ok=True)
    libero_90_shared = [
        write_libero(os.path.join(shared_dir, f"{t[0]}_demo.hdf5"), t, rng, 3, [args.frames], 16, suite="libero_90")
        for t in LIBERO_90_SHARED
    ]
    goal_dir = os.path.join(out, "libero_goal_published")
    os.makedirs(goal_dir, exist_ok=True)
    # The second file names its BDDL file in env_args only.
    libero_goal = [
        write_libero(os.path.join(goal_dir, f"{t[0]}_demo.hdf5"), t, rng, 3, [args.frames], 16, suite="libero_goal", bddl_attr=k == 0)
        for k, t in enumerate(LIBERO_GOAL_PUBLISHED)
    ]
    robomimic_dir = os.path.join(out, "robomimic")
    os.makedirs(robomimic_dir, exist_ok=True)
    robomimic = write_robomimic(os.path.join(robomimic_dir, "lift_image.hdf5"), rng, 4, args.frames, 84)
    multitask_dir = os.path.join(out, "multitask")
    os.makedirs(multitask_dir, exist_ok=True)
    # robomimic-style files of several tasks carry each demonstration's language on its group.
    multitask = write_robomimic(
        os.path.join(multitask_dir, "kitchen.hdf5"), rng, 5, args.frames, 16,
        languages=["open the top drawer", "put the bowl on the plate"],
    )
    agibot = write_agibot(os.path.join(out, "agibot"), rng, 3 * args.frames, videos=True)
    bad = os.path.join(out, "bad")
    os.makedirs(bad, exist_ok=True)
    for fault in ("missing_key", "short_state", "nan"):
        write_libero(os.path.join(bad, f"libero_{fault}.hdf5"), LIBERO_TASKS[0], rng, 3, [args.frames], 16, faults=(fault,))
    with h5py.File(os.path.join(bad, "no_language.hdf5"), "w") as f:
        f.create_group("data").create_group("demo_0").create_dataset("actions", data=np.zeros((3, 7)))
    for fault in ("narrow_joints", "no_gripper_action"):
        write_agibot(os.path.join(bad, f"agibot_{fault}"), rng, args.frames, faults=(fault,))
    write_agibot(os.path.join(bad, "agibot_short_video"), rng, 3 * args.frames, faults=("short_video",), videos=True)
    with open(os.path.join(out, "expected.json"), "w") as fh:
        json.dump({"libero": libero, "libero_90_shared": libero_90_shared, "libero_goal_published": libero_goal,
                   "robomimic": robomimic, "multitask": multitask, "agibot": agibot}, fh)


if __name__ == "__main__":
    main()
