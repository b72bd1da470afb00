#!/usr/bin/env python3
"""Reference worker-machine relation classifier (`relation@v1`), the seed's OnlyRel setting:
both boxes, the machine's class and their recent motion in, p(relation) out for guiding,
adjusting, filling (co-working) and not-co-working.

Runs by hand, never in CI:

  1. generate   random co-working / non-co-working episodes as scenario files, simulated with
                `sitecap simulate` (train seeds 1-12, held-out seeds 101-103);
  2. train      features from the annotation layers' boxes and relations, a small MLP;
  3. export     ONNX (opset 17, dynamic batch) and the model card with Recall@5 on the held-out
                episodes.

  python models/train/relation.py all --work /tmp/relation --out models/relation/v1

Needs a Python with torch, onnx, onnxruntime, numpy, mcap==1.6.0, mcap-protobuf-support.

The features are defined once, in `features()`, and replay computes the same numbers
(replay/src/relate.rs); the card's [features] table lists them in order.
"""
import argparse
import hashlib
import json
import math
import os
import random
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SITECAP = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "sitecap")
RELATIONS = ["guiding", "adjusting", "filling", "not-co-working"]
MACHINES = ["excavator", "wheel loader", "truck", "robot"]
HISTORY = 10  # frames of motion (1 s at 10 frames/s)
FEATURES = [
    "worker centre x / image width", "worker centre y / image height",
    "worker width / worker height", "machine width / worker height", "machine height / worker height",
    "centre offset x / worker height", "centre offset y / worker height",
    "foot offset x / worker height", "foot offset y / worker height",
    "worker motion x / worker height", "worker motion y / worker height",
    "machine motion x / worker height", "machine motion y / worker height",
    "offset change x / worker height", "offset change y / worker height",
    "machine is excavator", "machine is wheel loader", "machine is truck", "machine is robot",
    "box IoU",
]
TRAIN_SEEDS = list(range(1, 13))
TEST_SEEDS = [101, 102, 103]

HEADER = """[scenario]
name = "episodes-{seed}"
description = "Random co-working and non-co-working episodes (relation training)"
duration_s = 30.0
fps = 10.0

[ground]
extent_m = [-40.0, -30.0, 40.0, 32.0]
texture = "gravel"
tyre_tracks = 4

[reference]
center_m = [-12.0, 2.0]
yaw_deg = 10.0
width_m = 2.89

[camera]
name = "uav1"
kind = "uav"
hfov_deg = 68.0
position_m = [-2.0, -34.0, 38.0]
yaw_deg = 90.0
tilt_deg = 32.0
drift_m_s = [0.15, 0.1, 0.0]
yaw_rate_deg_s = 0.3
wobble_m = 0.4
wobble_deg = 0.8

[effects]
occlusion = 0.05
"""


def fmt_path(points):
    """Waypoints, kept on the ground plane (a following worker may be pushed off it)."""
    clamp = lambda v, lo, hi: max(lo, min(hi, v))
    return "[" + ", ".join(f"[{clamp(x, -38.0, 38.0):.2f}, {clamp(y, -28.0, 30.0):.2f}]" for x, y in points) + "]"


def episode_scenario(seed):
    """Machines at random places and headings; for some, a co-working worker that moves with
    the machine (guiding a moving one alongside, filling or adjusting next to a slow or still
    one); and workers who are not co-working: walking past or through zones, standing apart."""
    rng = random.Random(seed)
    ents, rels = [], []
    next_worker = 10
    for mid in range(1, 5):
        cls = rng.choice(MACHINES)
        x0, y0 = rng.uniform(-28, 24), rng.uniform(-18, 22)
        ent = {"id": mid, "class": cls}
        if cls == "excavator":
            ent["path_m"] = [(x0, y0)]
            ent["heading_deg"] = rng.uniform(-180, 180)
            ent["slew_deg_s"] = rng.uniform(10, 30)
            moving = None
        else:
            ang = rng.uniform(0, 2 * math.pi)
            length = rng.uniform(6, 22) if cls != "robot" else rng.uniform(3, 7)
            x1, y1 = x0 + length * math.cos(ang), y0 + length * math.sin(ang)
            ent["path_m"] = [(x0, y0), (x1, y1), (x0, y0), (x1, y1)]
            ent["speed_m_s"] = rng.uniform(1.2, 3.0) if cls != "robot" else rng.uniform(0.2, 0.6)
            moving = (ang, ent["speed_m_s"])
        ents.append(ent)
        if rng.random() < 0.6:
            w = {"id": next_worker, "class": "worker"}
            if moving and cls in ("wheel loader", "truck"):
                ang, speed = moving
                side = rng.choice([-1, 1]) * rng.uniform(2.5, 4.0)
                ox, oy = -math.sin(ang) * side, math.cos(ang) * side
                w["path_m"] = [(x + ox, y + oy) for x, y in ent["path_m"]]
                w["speed_m_s"] = speed
                w["action"] = "walk"
                rel = "guiding"
            elif moving:
                ang, speed = moving
                side = rng.choice([-1, 1]) * rng.uniform(1.2, 2.2)
                ox, oy = -math.sin(ang) * side, math.cos(ang) * side
                w["path_m"] = [(x + ox, y + oy) for x, y in ent["path_m"]]
                w["speed_m_s"] = speed
                w["action"] = rng.choice(["bend", "walk"])
                rel = rng.choice(["filling", "adjusting"])
            else:
                a = rng.uniform(0, 2 * math.pi)
                r = rng.uniform(3.0, 6.0)
                w["path_m"] = [(x0 + r * math.cos(a), y0 + r * math.sin(a))]
                w["heading_deg"] = math.degrees(a) + 180.0
                w["action"] = rng.choice(["bend", "stand"])
                rel = rng.choice(["filling", "adjusting", "guiding"])
            start = rng.choice([0.0, 0.0, rng.uniform(2, 12)])
            if start > 0:
                w["start_s"] = start
            ents.append(w)
            rels.append({"subject": next_worker, "object": mid, "relation": rel, "from_s": start, "to_s": 30.0})
            next_worker += 1
    for _ in range(rng.randint(2, 4)):
        w = {"id": next_worker, "class": "worker", "action": "walk"}
        kind = rng.random()
        if kind < 0.7:
            pts = [(rng.uniform(-32, 28), rng.uniform(-22, 26)) for _ in range(rng.randint(2, 4))]
            w["path_m"] = pts
            w["speed_m_s"] = rng.uniform(0.8, 1.8)
            w["start_s"] = rng.uniform(0, 10)
        else:
            w["path_m"] = [(rng.uniform(-32, 28), rng.uniform(-22, 26))]
            w["action"] = "stand"
        ents.append(w)
        next_worker += 1
    out = [HEADER.format(seed=seed)]
    for e in ents:
        out.append("[[entities]]")
        for k, v in e.items():
            if k == "path_m":
                out.append(f"path_m = {fmt_path(v)}")
            elif isinstance(v, str):
                out.append(f'{k} = "{v}"')
            else:
                out.append(f"{k} = {v:.3f}" if isinstance(v, float) else f"{k} = {v}")
        out.append("")
    for r in rels:
        out.append("[[relations]]")
        out.append(f"subject = {r['subject']}\nobject = {r['object']}\nrelation = \"{r['relation']}\"")
        out.append(f"from_s = {r['from_s']:.3f}\nto_s = {r['to_s']:.3f}\n")
    return "\n".join(out)


def generate(work):
    os.makedirs(work, exist_ok=True)
    for seed in TRAIN_SEEDS + TEST_SEEDS:
        done = os.path.join(work, f"sim-{seed}", "files.txt")
        if os.path.exists(done):
            continue
        scen = os.path.join(work, f"episodes-{seed}.toml")
        open(scen, "w").write(episode_scenario(seed))
        out = subprocess.run([SITECAP, "simulate", "--scenario", scen, "--seed", str(seed),
                              "--out", os.path.join(work, f"sim-{seed}")],
                             check=True, capture_output=True, text=True).stdout
        open(done, "w").write(out)
        print(f"simulated episodes {seed}", file=sys.stderr)


def read_layer(gt_path):
    """Per frame: boxes by track id with classes, and relations by (worker, machine)."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    frames = {}
    with open(gt_path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, d in r.iter_decoded_messages():
            if channel.topic.endswith("/objects"):
                fr = frames.setdefault(message.log_time, {"objects": {}, "relations": {}})
                for o in d.objects:
                    fr["objects"][o.track_id] = (o.class_name, (o.box.x, o.box.y, o.box.width, o.box.height))
            elif channel.topic.endswith("/relations"):
                fr = frames.setdefault(message.log_time, {"objects": {}, "relations": {}})
                for rel in d.relations:
                    fr["relations"][(rel.subject_track_id, rel.object_track_id)] = rel.relation
    return [frames[t] for t in sorted(frames)]


def iou(a, b):
    ix = min(a[0] + a[2], b[0] + b[2]) - max(a[0], b[0])
    iy = min(a[1] + a[3], b[1] + b[3]) - max(a[1], b[1])
    if ix <= 0 or iy <= 0:
        return 0.0
    i = ix * iy
    return i / (a[2] * a[3] + b[2] * b[3] - i)


def features(w_hist, m_hist, m_class, width, height):
    """The pair's 20 features; histories are boxes (x, y, w, h), oldest first, newest last.
    replay/src/relate.rs computes exactly these."""
    w, m = w_hist[-1], m_hist[-1]
    w0, m0 = w_hist[0], m_hist[0]
    s = max(w[3], 1.0)
    c = lambda b: (b[0] + b[2] / 2.0, b[1] + b[3] / 2.0)
    foot = lambda b: (b[0] + b[2] / 2.0, b[1] + b[3])
    (wx, wy), (mx, my) = c(w), c(m)
    (wx0, wy0), (mx0, my0) = c(w0), c(m0)
    (wfx, wfy), (mfx, mfy) = foot(w), foot(m)
    f = [wx / width, wy / height, w[2] / s, m[2] / s, m[3] / s,
         (mx - wx) / s, (my - wy) / s, (mfx - wfx) / s, (mfy - wfy) / s,
         (wx - wx0) / s, (wy - wy0) / s, (mx - mx0) / s, (my - my0) / s,
         ((mx - wx) - (mx0 - wx0)) / s, ((my - wy) - (my0 - wy0)) / s]
    f += [1.0 if m_class == k else 0.0 for k in MACHINES]
    f.append(iou(w, m))
    return [max(-50.0, min(50.0, v)) for v in f]


def dataset(work, seeds):
    """Features and labels of every worker-machine pair of every frame; and per frame the
    pairs (for Recall@K)."""
    xs, ys, frames_idx = [], [], []
    for seed in seeds:
        gt = open(os.path.join(work, f"sim-{seed}", "files.txt")).read().split()[1]
        frames = read_layer(gt)
        hist = {}
        for fi, fr in enumerate(frames):
            for tid, (cls, box) in fr["objects"].items():
                h = hist.setdefault(tid, [])
                h.append(box)
                del h[:-HISTORY]
            pairs = []
            for (wid, mid), rel in sorted(fr["relations"].items()):
                if wid not in fr["objects"] or mid not in fr["objects"]:
                    continue
                mcls = fr["objects"][mid][0]
                if mcls not in MACHINES:
                    continue
                xs.append(features(hist[wid], hist[mid], mcls, 1280.0, 720.0))
                ys.append(RELATIONS.index(rel))
                pairs.append(len(xs) - 1)
            frames_idx.append(pairs)
    return np.array(xs, np.float32), np.array(ys, np.int64), frames_idx


def recall_at_k(probs, ys, frames_idx, k=5):
    """Recall@K over (worker, relation, machine) triplets: per frame, the K best-scored
    co-working triplets among all pairs x {guiding, adjusting, filling}; a true co-working
    triplet is recalled when it is among them."""
    found = total = 0
    for pairs in frames_idx:
        cand = [(probs[i, r], i, r) for i in pairs for r in range(3)]
        cand.sort(key=lambda c: -c[0])
        top = {(i, r) for _, i, r in cand[:k]}
        for i in pairs:
            if ys[i] < 3:
                total += 1
                found += (i, ys[i]) in top
    return found / max(total, 1), total


def train(work, out, epochs, seed):
    import torch
    torch.manual_seed(seed)
    np.random.seed(seed)
    xtr, ytr, _ = dataset(work, TRAIN_SEEDS)
    xte, yte, fte = dataset(work, TEST_SEEDS)
    mean, std = xtr.mean(0), xtr.std(0) + 1e-6
    counts = np.bincount(ytr, minlength=4).astype(np.float64)
    weights = torch.tensor((counts.sum() / (4 * np.maximum(counts, 1))) ** 0.5, dtype=torch.float32)

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.register_buffer("mean", torch.tensor(mean))
            self.register_buffer("std", torch.tensor(std))
            self.mlp = torch.nn.Sequential(
                torch.nn.Linear(len(FEATURES), 64), torch.nn.ReLU(),
                torch.nn.Linear(64, 64), torch.nn.ReLU(),
                torch.nn.Linear(64, 4))

        def forward(self, x):
            return torch.softmax(self.mlp((x - self.mean) / self.std), dim=-1)

    net = Net()
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=1e-4)
    xt, yt = torch.tensor(xtr), torch.tensor(ytr)
    started = time.time()
    for epoch in range(epochs):
        perm = torch.randperm(len(xt))
        for b in range(0, len(xt), 256):
            idx = perm[b:b + 256]
            p = net(xt[idx])
            loss = torch.nn.functional.nll_loss(torch.log(p + 1e-9), yt[idx], weight=weights)
            opt.zero_grad()
            loss.backward()
            opt.step()
    wall = time.time() - started
    net.eval()
    with torch.no_grad():
        pte = net(torch.tensor(xte)).numpy()
    r5, n_true = recall_at_k(pte, yte, fte, 5)
    acc = float((pte.argmax(1) == yte).mean())
    cw_true, cw_pred = yte < 3, pte[:, 3] < 0.5
    cw_acc = float((cw_true == cw_pred).mean())
    os.makedirs(out, exist_ok=True)
    onnx_path = os.path.join(out, "model.onnx")
    torch.onnx.export(net, torch.zeros(1, len(FEATURES)), onnx_path, input_names=["pair"],
                      output_names=["relation"], dynamic_axes={"pair": {0: "pairs"}, "relation": {0: "pairs"}},
                      opset_version=17, dynamo=False)
    import onnxruntime as ort
    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    check = sess.run(None, {"pair": xte[:64]})[0]
    assert np.abs(check - pte[:64]).max() < 1e-5, "onnxruntime and torch disagree"
    sha = hashlib.sha256(open(onnx_path, "rb").read()).hexdigest()
    card = f'''name = "relation"
version = "v1"
sha256 = "{sha}"
task = "relate"
description = "sitecap reference worker-machine relation classifier v1 (the seed's OnlyRel setting: boxes, machine class and 1 s of motion in; p(relation) out): an MLP 20-64-64-4 with the feature standardization inside the graph"
classes = {json.dumps(RELATIONS)}
trained_by = "models/train/relation.py"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

[input]
name = "pair"
shape = [-1, {len(FEATURES)}]
dtype = "float32"
layout = "pair-features"

[output]
name = "relation"
shape = [-1, 4]
dtype = "float32"
layout = "softmax"              # probabilities of the classes above; p(co-working) = 1 - p(not-co-working)

[features]
history_frames = {HISTORY}         # boxes of the last {HISTORY} frames of each track, oldest first (fewer while a track is young)
order = {json.dumps(FEATURES)}
clip = [-50.0, 50.0]
note = "boxes (x, y, w, h) in frame pixels; worker height is the unit of every offset and motion; replay/src/relate.rs computes the same"

[training]
data = "random co-working and non-co-working episodes (models/train/relation.py generate), simulated by sitecap simulate, ground-truth boxes and relations of every worker-machine pair and frame"
train_seeds = {json.dumps(TRAIN_SEEDS)}
pairs = {len(xtr)}
class_counts = {json.dumps([int(c) for c in counts])}
seed = {seed}
epochs = {epochs}
optimizer = "AdamW lr 3e-3, batch 256, class-weighted NLL (weights sqrt of inverse frequency)"
wall_time_s = {wall:.0f}
hardware = "this 2-core machine, CPU"

[validation]
held_out = "episodes of seeds {TEST_SEEDS} (never used in training), ground-truth boxes"
pairs = {len(xte)}
co_working_triplets = {n_true}
recall_at_5 = {r5:.4f}          # seed (OnlyRel): 0.9063
accuracy = {acc:.4f}            # argmax over the four classes
co_working_accuracy = {cw_acc:.4f}   # p(co-working) >= 0.5 against co-working or not
'''
    open(os.path.join(out, "card.toml"), "w").write(card)
    print(json.dumps({"recall_at_5": r5, "accuracy": acc, "co_working_accuracy": cw_acc,
                      "train_pairs": len(xtr), "test_pairs": len(xte), "wall_s": wall}))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["generate", "train", "all"])
    ap.add_argument("--work", default="/tmp/sitecap-relation")
    ap.add_argument("--out", default=os.path.join(ROOT, "models/relation/v1"))
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    if a.what in ("generate", "all"):
        generate(a.work)
    if a.what in ("train", "all"):
        train(a.work, a.out, a.epochs, a.seed)


if __name__ == "__main__":
    main()
