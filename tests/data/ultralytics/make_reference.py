"""Reference outputs of Ultralytics' pre/post-processing for replay's unit test (numpy only).

Writes post.json: a raw YOLOv8-layout output [1, 4+C, N] drawn from a fixed seed, and for a
few frame sizes the letterbox geometry and the detections that Ultralytics' `predict` makes
of that output, computed here independently of sitecap with Ultralytics' formulas
(ultralytics/data/augment.py LetterBox with auto=False, center=True; utils/nms.py
non_max_suppression and utils/ops.py scale_boxes, as of Ultralytics 8.4.190). Python's round
is half-to-even, as in Ultralytics.

    .sitecap/venv/bin/python tests/data/ultralytics/make_reference.py
"""
import json
import os

import numpy as np

CONF, IOU, MAX_DET, C, N, SIZE = 0.25, 0.7, 300, 3, 64, 640


def letterbox_geometry(h0, w0, new=(SIZE, SIZE)):
    r = min(new[0] / h0, new[1] / w0)
    nw, nh = int(round(w0 * r)), int(round(h0 * r))
    dw, dh = (new[1] - nw) / 2, (new[0] - nh) / 2
    top, bottom = int(round(dh - 0.1)), int(round(dh + 0.1))
    left, right = int(round(dw - 0.1)), int(round(dw + 0.1))
    return dict(resized=[nw, nh], top=top, bottom=bottom, left=left, right=right)


def iou_one(b, others):
    x0 = np.maximum(b[0], others[:, 0])
    y0 = np.maximum(b[1], others[:, 1])
    x1 = np.minimum(b[2], others[:, 2])
    y1 = np.minimum(b[3], others[:, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    a = (b[2] - b[0]) * (b[3] - b[1])
    ao = (others[:, 2] - others[:, 0]) * (others[:, 3] - others[:, 1])
    return inter / (a + ao - inter)


def postprocess(raw, h0, w0):
    p = raw[0].T.astype(np.float64)  # [N, 4+C]
    scores = p[:, 4:]
    conf, cls = scores.max(1), scores.argmax(1)
    keep = conf > CONF
    p, conf, cls = p[keep], conf[keep], cls[keep]
    xyxy = np.stack([p[:, 0] - p[:, 2] / 2, p[:, 1] - p[:, 3] / 2,
                     p[:, 0] + p[:, 2] / 2, p[:, 1] + p[:, 3] / 2], 1)
    order = sorted(range(len(conf)), key=lambda i: (-conf[i], i))
    kept = []
    for i in order:
        same = [k for k in kept if cls[k] == cls[i]]
        if same and (iou_one(xyxy[i], xyxy[same]) > IOU).any():
            continue
        kept.append(i)
    kept = kept[:MAX_DET]
    # scale_boxes of Ultralytics 8.4: each axis's own gain, the rounded resized side over
    # the original one, and the padding of the rounded sides.
    gain = min(SIZE / h0, SIZE / w0)
    new_h, new_w = (max(int(round(x * gain)), 1) for x in (h0, w0))
    gain_y, gain_x = new_h / h0, new_w / w0
    pad = (round((SIZE - new_w) / 2 - 0.1), round((SIZE - new_h) / 2 - 0.1))
    out = []
    for i in kept:
        b = xyxy[i].copy()
        b[[0, 2]] = np.clip((b[[0, 2]] - pad[0]) / gain_x, 0, w0)
        b[[1, 3]] = np.clip((b[[1, 3]] - pad[1]) / gain_y, 0, h0)
        out.append(dict(xyxy=[float(v) for v in b], score=float(conf[i]), cls=int(cls[i])))
    return out


rng = np.random.RandomState(0)
centres = rng.uniform(0, SIZE, (N, 2))
# Clusters of near-duplicate boxes, so that NMS has work to do.
centres[N // 2:] = centres[: N // 2] + rng.normal(0, 4, (N // 2, 2))
sizes = rng.uniform(20, 200, (N, 2))
sizes[N // 2:] = sizes[: N // 2] * rng.uniform(0.9, 1.1, (N // 2, 2))
logits = rng.normal(-2.0, 1.5, (N, C))
logits[N // 2:] = logits[: N // 2] + rng.normal(0, 0.3, (N // 2, C))
scores = 1 / (1 + np.exp(-logits))
raw = np.concatenate([centres, sizes, scores], 1).T[None].astype(np.float32)
frames = [(720, 1280), (725, 1280), (333, 1000), (640, 640), (480, 360), (177, 284), (1750, 1796)]
ref = dict(
    classes=C, anchors=N, size=SIZE, conf=CONF, iou=IOU,
    raw=[float(v) for v in raw.ravel()],
    frames=[dict(height=h, width=w, letterbox=letterbox_geometry(h, w), detections=postprocess(raw, h, w))
            for h, w in frames],
)
with open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "post.json"), "w") as f:
    json.dump(ref, f)
    f.write("\n")
