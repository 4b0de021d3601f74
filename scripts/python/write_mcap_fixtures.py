"""Writes small robot-episode recordings in Stellar's MCAP layout with tools that share no code
with Stellar, for stellar-mcap's tests (datasets/mcap/tests/external.rs).

Writers: the PyPI `rosbags` package (its rosbag2 MCAP storage plugin, the format `ros2 bag
record -s mcap` produces) and `mcap-ros2-support` (Foxglove's reference ROS 2 MCAP writer).
Every good file holds the same episode:

- `/robot/joint_states`  sensor_msgs/msg/JointState, 3 joints at 50 Hz (position and velocity)
  for 400 ms
- `/robot/arm_cmd`       sensor_msgs/msg/JointState, 3 joint position commands at 25 Hz
- `/robot/gripper_cmd`   sensor_msgs/msg/JointState, 1 gripper command at 10 Hz
- `/task/instruction`    std_msgs/msg/String, once at the start
- `/camera/front/image_raw`             sensor_msgs/msg/Image rgb8, 10 Hz
- `/camera/wrist/image_raw/compressed`  sensor_msgs/msg/CompressedImage jpeg, 10 Hz
- `/camera/top/image_raw/compressed`    sensor_msgs/msg/CompressedImage png, 10 Hz

(the mcap-ros2-support files also carry a `task` metadata record with the instruction and
`success`; rosbags has no API for metadata records). The files differ in writer, chunk
compression (none, zstd, lz4) and CDR byte order. Bad files each break one thing: a NaN
position, an unknown schema on a command topic, a joint-state message with a joint missing,
a raw image with too few bytes.

Beside each FILE.mcap it writes FILE.json with the values it wrote: per topic the joint names
and every message's log time and positions; per camera every frame's log time and pixels as
encoded (base64 of height x width x 3 RGB bytes); for JPEG also the pixels PIL (libjpeg)
decodes from the written bytes, the reference for a lossy format; for the raw camera also the
frames resized by PIL's box filter, the reference for the reader's resize.

Usage: write_mcap_fixtures.py OUT_DIR   (python from scripts/mcap-env.sh)
"""

import base64
import io
import json
import shutil
import sys
import tempfile
from pathlib import Path

from importlib.metadata import version

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer
from PIL import Image as PilImage
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as BagWriter
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

# A wall-clock start (2023-11-14), so header stamps use the full seconds field.
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
INSTRUCTION = "Pick up the red block and place it in the bin \u2014 gently."
STATE_TOPIC = "/robot/joint_states"
ARM_TOPIC = "/robot/arm_cmd"
GRIPPER_TOPIC = "/robot/gripper_cmd"
INSTRUCTION_TOPIC = "/task/instruction"
RAW_TOPIC = "/camera/front/image_raw"
JPEG_TOPIC = "/camera/wrist/image_raw/compressed"
PNG_TOPIC = "/camera/top/image_raw/compressed"
ARM_JOINTS = ["shoulder", "elbow", "wrist"]
HEIGHT, WIDTH = 12, 16
# The raw camera's frames are also resized by PIL's box filter to this size (not integer
# factors of 12 x 16), the reference for the reader's resize.
RESIZED = (5, 7)
JPEG_QUALITY = 90

# The ROS 2 definitions mcap-ros2-support encodes with, written out here from the ROS 2 msg
# files (not taken from Stellar), dependencies appended as rosbag2 stores them.
SEP = "=" * 80 + "\n"
HEADER_DEPS = (
    SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
MSGDEFS = {
    "sensor_msgs/msg/JointState": "std_msgs/Header header\nstring[] name\nfloat64[] position\n"
    "float64[] velocity\nfloat64[] effort\n" + HEADER_DEPS,
    "std_msgs/msg/String": "string data\n",
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\n"
    "string encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n" + HEADER_DEPS,
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n"
    + HEADER_DEPS,
    "geometry_msgs/msg/Twist": "Vector3 linear\nVector3 angular\n" + SEP
    + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
}


def episode(bad=None):
    """The episode as a list of (topic, schema, log_time, fields); fields in ROS 2 names.

    `bad` breaks one thing: "nan", "schema", "dimension" or "image".
    """
    rng = np.random.default_rng(12)
    msgs = [(INSTRUCTION_TOPIC, "std_msgs/msg/String", T0, {"data": INSTRUCTION})]
    for k in range(21):  # 0..400 ms at 50 Hz
        pos = [float(x) for x in rng.uniform(-1.5, 1.5, 3)]
        vel = [float(x) for x in rng.uniform(-0.5, 0.5, 3)]
        if bad == "nan" and k == 5:
            pos[1] = float("nan")
        names = list(ARM_JOINTS)
        if bad == "dimension" and k == 9:
            names, pos, vel = names[:2], pos[:2], vel[:2]
        msgs.append((STATE_TOPIC, "sensor_msgs/msg/JointState", T0 + k * 20 * MS,
                     joint_state(T0 + k * 20 * MS, "base_link", names, pos, vel)))
    for k in range(11):  # 0..400 ms at 25 Hz
        t = T0 + k * 40 * MS
        pos = [float(x) for x in rng.uniform(-1.5, 1.5, 3)]
        if bad == "schema":
            msgs.append((ARM_TOPIC, "geometry_msgs/msg/Twist", t, twist(pos)))
        else:
            msgs.append((ARM_TOPIC, "sensor_msgs/msg/JointState", t,
                         joint_state(t, "", ARM_JOINTS, pos, [])))
    for k in range(5):  # 0..400 ms at 10 Hz
        t = T0 + k * 100 * MS
        pos = [float(rng.uniform(0.0, 1.0))]
        msgs.append((GRIPPER_TOPIC, "sensor_msgs/msg/JointState", t,
                     joint_state(t, "", ["gripper"], pos, [])))
    if bad in (None, "image"):
        for k in range(5):
            t = T0 + k * 100 * MS
            msgs.append((RAW_TOPIC, "sensor_msgs/msg/Image", t, raw_image(t, k, bad)))
            if bad is None:
                msgs.append((JPEG_TOPIC, "sensor_msgs/msg/CompressedImage", t,
                             compressed(t, k, "jpeg")))
                msgs.append((PNG_TOPIC, "sensor_msgs/msg/CompressedImage", t,
                             compressed(t, k, "png")))
    # Writers interleave topics in time order, as a recorder does.
    msgs.sort(key=lambda m: m[2])
    return msgs


def stamp(t):
    return {"sec": t // 1_000_000_000, "nanosec": t % 1_000_000_000}


def joint_state(t, frame, names, pos, vel):
    return {"header": {"stamp": stamp(t), "frame_id": frame}, "name": names,
            "position": pos, "velocity": vel, "effort": []}


def twist(v):
    return {"linear": {"x": v[0], "y": v[1], "z": v[2]}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}


def pixels(k, salt):
    """A smooth gradient with a bright square that moves with the frame index `k`."""
    y, x = np.mgrid[0:HEIGHT, 0:WIDTH]
    img = np.stack([x * 15 + salt, y * 20, (x + y) * 8 + 3 * k], axis=-1) % 256
    img[2:6, k + 2:k + 6] = [250, 240 - 10 * k, 30]
    return img.astype(np.uint8)


def raw_image(t, k, bad):
    px = pixels(k, 0)
    data = px.tobytes()
    if bad == "image" and k == 2:
        data = data[:-WIDTH * 3]  # one row short
    return {"header": {"stamp": stamp(t), "frame_id": "front_camera"}, "height": HEIGHT,
            "width": WIDTH, "encoding": "rgb8", "is_bigendian": 0, "step": WIDTH * 3,
            "data": data, "_pixels": px}


def compressed(t, k, fmt):
    px = pixels(k, 40 if fmt == "jpeg" else 90)
    buf = io.BytesIO()
    if fmt == "jpeg":
        PilImage.fromarray(px).save(buf, format="JPEG", quality=JPEG_QUALITY)
    else:
        PilImage.fromarray(px).save(buf, format="PNG")
    data = buf.getvalue()
    out = {"header": {"stamp": stamp(t), "frame_id": f"{fmt}_camera"}, "format": fmt,
           "data": data, "_pixels": px}
    if fmt == "jpeg":
        out["_reference"] = np.asarray(PilImage.open(io.BytesIO(data)).convert("RGB"))
    return out


def wire(fields):
    """The fields a writer serialises (the `_` keys are the sidecar's)."""
    return {k: v for k, v in fields.items() if not k.startswith("_")}


def b64(a):
    return base64.b64encode(np.ascontiguousarray(a, dtype=np.uint8).tobytes()).decode()


def sidecar(msgs, writer, compression, endianness, metadata):
    joints, cameras = {}, {}
    for topic, schema, t, f in msgs:
        if schema == "sensor_msgs/msg/JointState":
            j = joints.setdefault(topic, {"names": f["name"], "messages": []})
            # NaN is not JSON: written as the string "NaN".
            j["messages"].append({"log_time": t, "names": f["name"],
                                  "position": [p if p == p else "NaN" for p in f["position"]]})
        elif schema in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
            fmt = f.get("encoding") or f["format"]
            c = cameras.setdefault(topic, {"schema": schema, "format": fmt, "height": HEIGHT,
                                           "width": WIDTH, "channels": 3, "messages": []})
            m = {"log_time": t, "pixels_b64": b64(f["_pixels"])}
            if "_reference" in f:
                m["reference_b64"] = b64(f["_reference"])
            if topic == RAW_TOPIC:
                c["resized"] = {"height": RESIZED[0], "width": RESIZED[1], "filter": "PIL Image.BOX"}
                small = PilImage.fromarray(f["_pixels"]).resize(
                    (RESIZED[1], RESIZED[0]), PilImage.Resampling.BOX)
                m["resized_b64"] = b64(np.asarray(small))
            c["messages"].append(m)
    return {
        "writer": writer,
        "chunk_compression": compression,
        "cdr_byte_order": endianness,
        "start_ns": T0,
        "instruction": INSTRUCTION,
        "instruction_topic": INSTRUCTION_TOPIC,
        "metadata": metadata,
        "jpeg_quality": JPEG_QUALITY,
        "joint_topics": joints,
        "camera_topics": cameras,
    }


def write_rosbags(path, msgs, compression, little_endian=True):
    ts = get_typestore(Stores.ROS2_JAZZY)
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        writer = BagWriter(bag, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            # STORAGE mode: the MCAP storage plugin compresses its chunks with zstd.
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with writer:
            conns = {}
            for topic, schema, t, f in msgs:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, schema, typestore=ts)
                writer.write(conns[topic], t, ts.serialize_cdr(to_rosbags(ts, schema, wire(f)),
                                                               schema, little_endian=little_endian))
        (mcap_file,) = bag.glob("*.mcap")
        shutil.move(mcap_file, path)


def to_rosbags(ts, schema, f):
    """A rosbags message object from the plain fields."""
    types = ts.types
    Time = types["builtin_interfaces/msg/Time"]
    Header = types["std_msgs/msg/Header"]

    def header(h):
        return Header(stamp=Time(sec=h["stamp"]["sec"], nanosec=h["stamp"]["nanosec"]),
                      frame_id=h["frame_id"])

    cls = types[schema]
    if schema == "std_msgs/msg/String":
        return cls(data=f["data"])
    if schema == "sensor_msgs/msg/JointState":
        return cls(header=header(f["header"]), name=f["name"],
                   position=np.array(f["position"], dtype=np.float64),
                   velocity=np.array(f["velocity"], dtype=np.float64),
                   effort=np.array(f["effort"], dtype=np.float64))
    if schema == "sensor_msgs/msg/Image":
        return cls(header=header(f["header"]), height=f["height"], width=f["width"],
                   encoding=f["encoding"], is_bigendian=f["is_bigendian"], step=f["step"],
                   data=np.frombuffer(f["data"], dtype=np.uint8))
    if schema == "sensor_msgs/msg/CompressedImage":
        return cls(header=header(f["header"]), format=f["format"],
                   data=np.frombuffer(f["data"], dtype=np.uint8))
    if schema == "geometry_msgs/msg/Twist":
        V = types["geometry_msgs/msg/Vector3"]
        return cls(linear=V(**f["linear"]), angular=V(**f["angular"]))
    raise ValueError(schema)


def write_mcap_ros2(path, msgs, compression, metadata):
    kind = {"none": CompressionType.NONE, "lz4": CompressionType.LZ4,
            "zstd": CompressionType.ZSTD}[compression]
    with open(path, "wb") as out:
        # Small chunks, so that even these short files span several chunks.
        writer = Ros2Writer(out, chunk_size=4096, compression=kind)
        schemas = {}
        for seq, (topic, schema, t, f) in enumerate(msgs):
            if schema not in schemas:
                schemas[schema] = writer.register_msgdef(schema, MSGDEFS[schema])
            writer.write_message(topic, schemas[schema], wire(f), log_time=t, publish_time=t,
                                 sequence=seq)
        if metadata is not None:
            writer.add_metadata("task", metadata)
        writer.finish()


def main(out_dir):
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    good = episode()
    meta = {"instruction": INSTRUCTION, "success": "true"}
    rb = f"rosbags {version('rosbags')} (rosbag2 MCAP storage)"
    mr = f"mcap-ros2-support {version('mcap-ros2-support')} (mcap {version('mcap')})"
    files = [
        ("rosbags_plain", lambda p: write_rosbags(p, good, "none"), good, rb, "none", "little", None),
        ("rosbags_zstd", lambda p: write_rosbags(p, good, "zstd"), good, rb, "zstd", "little", None),
        ("rosbags_big_endian", lambda p: write_rosbags(p, good, "none", little_endian=False),
         good, rb, "none", "big", None),
        ("mcap_ros2_lz4", lambda p: write_mcap_ros2(p, good, "lz4", meta), good, mr, "lz4",
         "little", meta),
        ("mcap_ros2_zstd", lambda p: write_mcap_ros2(p, good, "zstd", meta), good, mr, "zstd",
         "little", meta),
    ]
    for bad in ("nan", "schema", "dimension", "image"):
        msgs = episode(bad)
        files.append((f"bad_{bad}", lambda p, m=msgs: write_mcap_ros2(p, m, "zstd", meta), msgs,
                      mr, "zstd", "little", meta))
    for name, write, msgs, writer, compression, order, metadata in files:
        path = out / f"{name}.mcap"
        path.unlink(missing_ok=True)
        write(path)
        card = sidecar(msgs, writer, compression, order, metadata)
        (out / f"{name}.json").write_text(json.dumps(card, separators=(",", ":")) + "\n")
        print(f"{path}: {path.stat().st_size} bytes")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: write_mcap_fixtures.py OUT_DIR")
    main(sys.argv[1])
