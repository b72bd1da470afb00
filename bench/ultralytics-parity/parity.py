"""Parity of sitecap's replay with Ultralytics' own `predict` on the same ONNX export, and
mAP of both against the excavator labels (issue #17, item 5). Run by hand with the venv that
has `ultralytics` (never a sitecap dependency), after train.py:

    /work/ml-venv/bin/python bench/ultralytics-parity/parity.py \
        --weights /tmp/parity/runs/excavator/weights/best.pt

It exports the weights to ONNX (opset 17, no NMS), imports the export into a registry under
--work with `sitecap models import`, ingests every photo of --data as a JPEG session (one
camera per image size: a camera's frames share a size), replays it with a detect-only
pipeline, and reads the run back with the repository's venv (run_objects.py). Ultralytics
predicts on the same files with the same export; every detection is matched (same class,
greedy by score, IoU > 0.5) and the largest box corner and score differences are printed.
Then `sitecap metrics coco` scores both detectors' outputs on the val split's labels, next to
Ultralytics' own `val`. Everything it writes stays under --work (the weights derive from
images without a licence).
"""
import argparse
import json
import os
import subprocess
import sys
from collections import defaultdict

import cv2
import numpy as np
from ultralytics import YOLO

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TARGET = os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target"))
NAME = "excavator-yolo"


def run(cmd):
    """Runs a command, returning its stdout; exits with its stderr when it fails."""
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"parity: {' '.join(cmd)} failed:\n{p.stderr}")
    return p.stdout


def photos(data):
    """(split, stem, path) of every image under DATA/images/<split>/, in a fixed order."""
    out = []
    for split in ("train", "val"):
        d = os.path.join(data, "images", split)
        for f in sorted(os.listdir(d), key=lambda n: (len(n), n)):
            out.append((split, os.path.splitext(f)[0], os.path.join(d, f)))
    return out


def export(weights, imgsz):
    path = YOLO(weights).export(format="onnx", opset=17, imgsz=imgsz, nms=False, dynamic=False)
    return str(path)


def session(sitecap, images, work):
    """One JPEG session, one camera per image size (ingest keeps each file byte for byte).
    Returns (session path, {camera: [image index, ...] in frame order})."""
    by_size = defaultdict(list)
    for i, (_, _, path) in enumerate(images):
        h, w = cv2.imread(path).shape[:2]
        by_size[(w, h)].append(i)
    cams = {}
    site = ['[site]\nid = "excavator-photos"\n', "[session]\nstart = 2026-01-01T00:00:00Z\n"]
    inputs = []
    for k, (size, idx) in enumerate(sorted(by_size.items())):
        cam = f"cam{k:03d}"
        d = os.path.join(work, "frames", cam)
        os.makedirs(d)
        for j, i in enumerate(idx):
            os.symlink(os.path.abspath(images[i][2]), os.path.join(d, f"{j:04d}.jpg"))
        cams[cam] = idx
        site.append(f'[[cameras]]\nname = "{cam}"\nkind = "cctv"\n')
        inputs.append(f"{cam}={d}")
    site.append('[[classes]]\nname = "excavator"\nkind = "machine"\naction_radius_m = 12.1\n')
    site_path = os.path.join(work, "site.toml")
    open(site_path, "w").write("\n".join(site))
    out = run([sitecap, "ingest", "--site", site_path, "--out", os.path.join(work, "session"),
               "--fps", "1", *inputs])
    return out.strip().splitlines()[-1], cams


def replay(sitecap, sess, registry, work, conf, iou):
    """sitecap's detections per image index: [[(xyxy, score, class)], ...]."""
    tag = f"{conf:g}"
    p = os.path.join(work, f"pipeline-{tag}.toml")
    open(p, "w").write(
        f'[pipeline]\nname = "parity-{tag}"\n\n[detect]\nmodel = "{NAME}@v1"\n'
        f"score_threshold = {conf}\niou_threshold = {iou}\nthreads = 1\n\n"
        "[track]\nenabled = false\n\n[rectify]\nenabled = false\n")
    out = run([sitecap, "replay", "--session", sess, "--pipeline", p, "--models", registry,
               "--out", os.path.join(work, f"run-{tag}")])
    run_path = out.strip().splitlines()[-1]
    reader = os.path.join(ROOT, ".sitecap", "venv", "bin", "python")
    return json.loads(run([reader, os.path.join(os.path.dirname(__file__), "run_objects.py"),
                           run_path]))


def by_image(objects, cams, n):
    """The run's per-topic frames back in image order."""
    out = [None] * n
    for cam, idx in cams.items():
        frames = objects.get(f"/run/{cam}/objects", [])
        if len(frames) != len(idx):
            sys.exit(f"parity: camera {cam} has {len(frames)} frames of objects, not {len(idx)}")
        for i, dets in zip(idx, frames):
            out[i] = [(np.array(d["xyxy"]), d["score"], d["class"]) for d in dets]
    return out


def predict(model, images, imgsz, conf, iou):
    out = []
    for _, _, path in images:
        r = model.predict(path, imgsz=imgsz, conf=conf, iou=iou, verbose=False)[0]
        b = r.boxes
        out.append([(xyxy.astype(np.float64), float(s), r.names[int(c)])
                    for xyxy, s, c in zip(b.xyxy.numpy(), b.conf.numpy(), b.cls.numpy())])
    return out


def compare(ours, theirs):
    """Greedy matching per frame: each of Ultralytics' detections, best score first, takes
    the free sitecap detection of its class nearest to it (largest corner difference plus
    1000 x the score difference; IoU cannot tell boxes clipped to zero width apart).
    Returns the table row and the worst pairs."""
    row = dict(frames=len(ours), ultralytics=0, sitecap=0, matched=0, box_px=0.0, score=0.0,
               unmatched_ultralytics=0, unmatched_sitecap=0, frames_differing=0)
    worst = []
    for i, (s, u) in enumerate(zip(ours, theirs)):
        row["ultralytics"] += len(u)
        row["sitecap"] += len(s)
        free = list(range(len(s)))
        differs = len(s) != len(u)
        for ub, us, uc in sorted(u, key=lambda d: -d[1]):
            cand = [(float(np.abs(s[k][0] - ub).max()) + 1e3 * abs(s[k][1] - us), k)
                    for k in free if s[k][2] == uc]
            if not cand:
                differs = True
                continue
            k = min(cand)[1]
            free.remove(k)
            row["matched"] += 1
            box, score = float(np.abs(s[k][0] - ub).max()), abs(s[k][1] - us)
            row["box_px"] = max(row["box_px"], box)
            row["score"] = max(row["score"], score)
            worst.append((box, score, i))
        row["unmatched_sitecap"] += len(free)
        row["unmatched_ultralytics"] += len(u) - (len(s) - len(free))
        row["frames_differing"] += bool(differs or free)
    worst.sort(reverse=True)
    return row, worst[:5]


def coco_gt(images, data, indices, path):
    """The val split's YOLO labels as COCO ground truth (category 1 = excavator)."""
    imgs, anns = [], []
    for i in indices:
        split, stem, p = images[i]
        h, w = cv2.imread(p).shape[:2]
        imgs.append({"id": i + 1, "file_name": stem, "width": w, "height": h})
        for line in open(os.path.join(data, "labels", split, stem + ".txt")):
            _, cx, cy, bw, bh = map(float, line.split())
            box = [(cx - bw / 2) * w, (cy - bh / 2) * h, bw * w, bh * h]
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": 1, "bbox": box,
                         "area": box[2] * box[3], "iscrowd": 0})
    json.dump({"images": imgs, "annotations": anns,
               "categories": [{"id": 1, "name": "excavator"}]}, open(path, "w"))


def coco_dt(dets, indices, path):
    out = []
    for i in indices:
        for xyxy, score, _ in dets[i]:
            x0, y0, x1, y1 = (float(v) for v in xyxy)
            out.append({"image_id": i + 1, "category_id": 1, "bbox": [x0, y0, x1 - x0, y1 - y0],
                        "score": score})
    json.dump(out, open(path, "w"))


def coco_metrics(sitecap, gt, dt):
    return json.loads(run([sitecap, "metrics", "coco", "--gt", gt, "--dt", dt, "--json"]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True)
    ap.add_argument("--data", default="/tmp/parity/data")
    ap.add_argument("--yaml", default="/tmp/parity/data.yaml")
    ap.add_argument("--work", default="/tmp/parity/work")
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--iou", type=float, default=0.7)
    ap.add_argument("--sitecap", default=os.path.join(TARGET, "release", "sitecap"))
    args = ap.parse_args()
    if os.path.exists(args.work):
        sys.exit(f"parity: {args.work} exists; remove it or name another --work")
    os.makedirs(args.work)
    onnx = export(args.weights, args.imgsz)
    registry = os.path.join(args.work, "registry")
    print(run([args.sitecap, "models", "import", onnx, "--name", NAME, "--version", "v1",
               "--registry", registry]).strip())
    images = photos(args.data)
    sess, cams = session(args.sitecap, images, args.work)
    print(f"session {sess}: {len(images)} photos, {len(cams)} cameras (one per size)")
    model = YOLO(onnx, task="detect")
    rows, dets = [], {}
    for conf in (0.25, 0.001):
        ours = by_image(replay(args.sitecap, sess, registry, args.work, conf, args.iou), cams,
                        len(images))
        theirs = predict(model, images, args.imgsz, conf, args.iou)
        row, worst = compare(ours, theirs)
        rows.append((conf, row))
        dets[conf] = (ours, theirs)
        print(f"conf {conf}: worst pairs (box px, score, image): "
              + ", ".join(f"({b:.2e}, {s:.2e}, {images[i][1]})" for b, s, i in worst))
    print("\n| conf | frames | detections (ultralytics / sitecap) | matched | max box diff (px) "
          "| max score diff | unmatched (ultralytics / sitecap) | frames differing |")
    print("|---|---|---|---|---|---|---|---|")
    for conf, r in rows:
        print(f"| {conf} | {r['frames']} | {r['ultralytics']} / {r['sitecap']} | {r['matched']} "
              f"| {r['box_px']:.2e} | {r['score']:.2e} | {r['unmatched_ultralytics']} / "
              f"{r['unmatched_sitecap']} | {r['frames_differing']} |")
    val = [i for i, (split, _, _) in enumerate(images) if split == "val"]
    gt = os.path.join(args.work, "val.gt.json")
    coco_gt(images, args.data, val, gt)
    ours, theirs = dets[0.001]
    coco_dt(ours, val, os.path.join(args.work, "sitecap.dt.json"))
    coco_dt(theirs, val, os.path.join(args.work, "ultralytics.dt.json"))
    ms = coco_metrics(args.sitecap, gt, os.path.join(args.work, "sitecap.dt.json"))
    mu = coco_metrics(args.sitecap, gt, os.path.join(args.work, "ultralytics.dt.json"))
    v = YOLO(onnx, task="detect").val(data=args.yaml, imgsz=args.imgsz, batch=1, conf=0.001,
                                       iou=args.iou, plots=False, workers=0, verbose=False)
    print(f"\nval split: {len(val)} photos; conf 0.001, NMS IoU {args.iou}")
    print("| scorer | detections | mAP@[.5:.95] | mAP@.5 |")
    print("|---|---|---|---|")
    print(f"| Ultralytics `val` (its own metric) | Ultralytics | {v.box.map:.4f} | {v.box.map50:.4f} |")
    print(f"| `sitecap metrics coco` | Ultralytics `predict` | {metric(mu, 'AP'):.4f} | "
          f"{metric(mu, 'AP50'):.4f} |")
    print(f"| `sitecap metrics coco` | sitecap replay | {metric(ms, 'AP'):.4f} | "
          f"{metric(ms, 'AP50'):.4f} |")
    json.dump({"parity": rows, "coco_sitecap": ms, "coco_ultralytics": mu,
               "ultralytics_val": {"map": v.box.map, "map50": v.box.map50}},
              open(os.path.join(args.work, "parity.json"), "w"), indent=1)


def metric(m, name):
    """A metric of `sitecap metrics coco --json` by name."""
    if name not in m:
        sys.exit(f"parity: no {name} in sitecap's metrics: {json.dumps(m)[:300]}")
    return m[name]


if __name__ == "__main__":
    main()
