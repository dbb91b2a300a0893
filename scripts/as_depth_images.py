"""Copy a simulated recording with depth images in place of its clouds, as a RealSense driver
records them by default (no pointcloud filter): ``/camera/depth/image_rect_raw`` (``16UC1``
millimetres, or ``32FC1`` metres) and ``/camera/depth/camera_info`` with the simulator's
intrinsics, stamped and framed as the clouds were. Every other topic, and
``ground_truth.json``, is copied as it is.

    .venv/bin/python scripts/as_depth_images.py REC OUT [--encoding 32FC1]
    .venv/bin/chair-perception detect OUT -o out.jsonl   # clouds from the depth images, said
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from sensor_msgs.msg import CameraInfo, Image

from chair_perception.core.camera import CameraModel
from chair_perception.errors import CloudFormatError
from chair_perception.io.bags import BagMessage, BagReader, BagWriter
from chair_perception.io.pointcloud import read_xyz

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recording_copy import copy_as_is, copy_recording

IMAGE_TOPIC = "/camera/depth/image_rect_raw"
INFO_TOPIC = "/camera/depth/camera_info"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recording", type=Path)
    parser.add_argument("output", type=Path)
    parser.add_argument("--encoding", choices=("16UC1", "32FC1"), default="16UC1")
    parser.add_argument("--cloud-topic", default="/camera/points")
    args = parser.parse_args(argv)
    truth = args.recording / "ground_truth.json"
    try:
        fields = json.loads(truth.read_text())["camera"]
        names = CameraModel.__dataclass_fields__
        camera = CameraModel(**{k: v for k, v in fields.items() if k in names})
    except (OSError, KeyError, TypeError, ValueError) as exc:
        print(f"as_depth_images: {truth}: no camera to take the intrinsics from ({exc})",
              file=sys.stderr)
        return 2

    def rewrite(reader: BagReader, writer: BagWriter, m: BagMessage) -> None:
        if m.topic != args.cloud_topic:
            copy_as_is(writer, m)
            return
        cloud = reader.deserialize(m)
        z = read_xyz(cloud)[..., 2].astype(np.float64)
        h, w = z.shape
        if (w, h) != (camera.width, camera.height):
            raise CloudFormatError(f"a {w} x {h} cloud from a {camera.width} x "
                                   f"{camera.height} camera: not organised")
        image = Image(header=cloud.header, height=h, width=w, encoding=args.encoding,
                      is_bigendian=0)
        if args.encoding == "16UC1":
            mm = np.where(np.isfinite(z), np.rint(z * 1e3), 0.0)
            data = np.where(mm <= 65535, mm, 0.0).astype("<u2")  # beyond: none
        else:
            data = np.where(np.isfinite(z), z, np.nan).astype("<f4")
        image.step = w * data.itemsize
        image.data = data.tobytes()
        k = camera.intrinsics()
        info = CameraInfo(header=cloud.header, height=h, width=w,
                          distortion_model="plumb_bob", d=[0.0] * 5,
                          k=k.reshape(-1).tolist(), r=np.eye(3).reshape(-1).tolist(),
                          p=np.column_stack([k, np.zeros(3)]).reshape(-1).tolist())
        writer.write(INFO_TOPIC, info, m.stamp_ns)
        writer.write(IMAGE_TOPIC, image, m.stamp_ns)

    return copy_recording(args.recording, args.output, rewrite, "as_depth_images")


if __name__ == "__main__":
    sys.exit(main())
