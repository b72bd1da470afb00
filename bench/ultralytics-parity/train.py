"""Train the small YOLOv8n that the parity check uses (by hand, with /work/ml-venv).

Ultralytics is never a dependency of sitecap: this script runs in a venv outside the
repository, on a copy of the excavator photos under /tmp (see README.md). The weights derive
from images without a licence, so they stay under /tmp too.
"""

import argparse
import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "2")

import torch  # noqa: E402
from ultralytics import YOLO  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="/tmp/parity/data.yaml")
    ap.add_argument("--out", default="/tmp/parity/runs")
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--epochs", type=int, default=40)
    args = ap.parse_args()
    torch.set_num_threads(2)
    # From scratch: no pretrained weights can be fetched here (no network), and the
    # architecture is the standard yolov8n one, so the export has the usual layout.
    model = YOLO("yolov8n.yaml")
    model.train(
        data=args.data,
        imgsz=args.imgsz,
        epochs=args.epochs,
        batch=16,
        workers=0,
        device="cpu",
        project=args.out,
        name="excavator",
        exist_ok=True,
        plots=False,
        seed=0,
        deterministic=True,
        pretrained=False,
        amp=False,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
