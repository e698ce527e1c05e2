"""Writes a rosbag2 recording (MCAP storage) of a TUM RGB-D folder, for agent/tests/tum_input.rs.

The messages are serialised by the rosbags package (its own CDR implementation, not ours) and the container is
written either by rosbags' rosbag2 Writer (a bag folder with metadata.yaml) or by the mcap package's Writer
(one .mcap file, zstd-compressed chunks), so the reader is checked against two independent writers.

Topics, as the Azure Kinect ROS driver names them: /rgb/image_raw (bgr8 or rgb8), /depth_to_rgb/image_raw
(16UC1 millimetres or 32FC1 metres), /rgb/camera_info, and /mocap/pose (geometry_msgs/PoseStamped ground
truth at the colour stamps). Header stamps carry the TUM stamps (rounded to nanoseconds).
"""

import argparse
import math
from pathlib import Path

import numpy as np
from PIL import Image as PilImage
from rosbags.typesys import Stores, get_typestore


def read_list(path):
    out = []
    for line in Path(path).read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            t, rel = line.split()
            out.append((float(t), rel))
    return out


def stamp(ts, t):
    sec = math.floor(t)
    nsec = int(round((t - sec) * 1e9))
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tum", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--writer", choices=["rosbags", "mcap"], required=True)
    ap.add_argument("--color-encoding", choices=["bgr8", "rgb8", "bgra8", "mono8"], default="bgr8")
    ap.add_argument("--depth-encoding", choices=["16UC1", "32FC1"], default="16UC1")
    ap.add_argument("--intrinsics", nargs=4, type=float, required=True, metavar=("FX", "FY", "CX", "CY"))
    ap.add_argument("--skip-topic", default="")
    ap.add_argument("--max-frames", type=int, default=0)
    a = ap.parse_args()
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    tum = Path(a.tum)
    rgb = read_list(tum / "rgb.txt")
    depth = read_list(tum / "depth.txt")
    if a.max_frames:
        rgb, depth = rgb[: a.max_frames], depth[: a.max_frames]
    gt = {}
    for line in (tum / "groundtruth.txt").read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            v = [float(x) for x in line.split()]
            gt[v[0]] = v[1:]
    fx, fy, cx, cy = a.intrinsics

    def header(t, frame):
        return T["std_msgs/msg/Header"](stamp=stamp(ts, t), frame_id=frame)

    messages = []  # (log time ns, topic, type, message)
    for i, ((tc, rc), (td, rd)) in enumerate(zip(rgb, depth)):
        img = np.asarray(PilImage.open(tum / rc).convert("RGB"), dtype=np.uint8)
        h, w, _ = img.shape
        if a.color_encoding == "bgr8":
            data, step = img[:, :, ::-1], w * 3
        elif a.color_encoding == "bgra8":
            data = np.concatenate([img[:, :, ::-1], np.full((h, w, 1), 255, np.uint8)], axis=2)
            step = w * 4
        elif a.color_encoding == "mono8":  # an encoding the reader must refuse
            data, step = img[:, :, 1], w
        else:
            data, step = img, w * 3
        color = T["sensor_msgs/msg/Image"](
            header=header(tc, "rgb_camera_link"), height=h, width=w, encoding=a.color_encoding, is_bigendian=0,
            step=step, data=np.ascontiguousarray(data).reshape(-1))
        raw = np.asarray(PilImage.open(tum / rd), dtype=np.uint16)  # TUM: 5000 per metre
        assert raw.shape == (h, w), raw.shape
        mm = (raw // 5).astype(np.uint16)
        assert np.array_equal(mm.astype(np.uint32) * 5, raw), "depth must be whole millimetres"
        if a.depth_encoding == "16UC1":
            ddata, dstep = mm.astype("<u2").view(np.uint8).reshape(-1), w * 2
        else:
            metres = np.where(mm > 0, mm.astype(np.float32) / np.float32(1000.0), np.float32("nan"))
            ddata, dstep = metres.astype("<f4").view(np.uint8).reshape(-1), w * 4
        dmsg = T["sensor_msgs/msg/Image"](
            header=header(td, "rgb_camera_link"), height=h, width=w, encoding=a.depth_encoding, is_bigendian=0,
            step=dstep, data=ddata)
        info = T["sensor_msgs/msg/CameraInfo"](
            header=header(tc, "rgb_camera_link"), height=h, width=w, distortion_model="plumb_bob",
            d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1], dtype=np.float64),
            r=np.eye(3).reshape(-1), p=np.array([fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], dtype=np.float64),
            binning_x=0, binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))
        log = int(round(tc * 1e9)) + 1_000_000  # recorded 1 ms after capture
        messages.append((log, "/rgb/image_raw", "sensor_msgs/msg/Image", color))
        messages.append((log, "/depth_to_rgb/image_raw", "sensor_msgs/msg/Image", dmsg))
        messages.append((log, "/rgb/camera_info", "sensor_msgs/msg/CameraInfo", info))
        if tc in gt:
            x, y, z, qx, qy, qz, qw = gt[tc]
            pose = T["geometry_msgs/msg/PoseStamped"](
                header=header(tc, "world"),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=x, y=y, z=z),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw)))
            messages.append((log, "/mocap/pose", "geometry_msgs/msg/PoseStamped", pose))
    messages = [m for m in messages if m[1] != a.skip_topic]
    out = Path(a.out)
    if a.writer == "rosbags":
        from rosbags.rosbag2 import StoragePlugin, Writer
        with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for log, topic, ty, msg in messages:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, ty, typestore=ts)
                w.write(conns[topic], log, ts.serialize_cdr(msg, ty))
    else:
        from mcap.writer import CompressionType, Writer
        with open(out, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD)
            w.start(profile="ros2", library="af-tests write_bag.py")
            schemas, channels = {}, {}
            for log, topic, ty, msg in messages:
                if ty not in schemas:
                    msgdef, _ = ts.generate_msgdef(ty, ros_version=2)
                    schemas[ty] = w.register_schema(name=ty, encoding="ros2msg", data=msgdef.encode())
                if topic not in channels:
                    channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=schemas[ty])
                w.add_message(channel_id=channels[topic], log_time=log, publish_time=log,
                              data=bytes(ts.serialize_cdr(msg, ty)))
            w.finish()


if __name__ == "__main__":
    main()
