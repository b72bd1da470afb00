#!/usr/bin/env python3
"""Reference worker-machine relation classifier (`relation@v1`, `relation@v2`), the seed's
OnlyRel setting: both boxes, the machine's class and their recent motion in, p(relation) out
for guiding, adjusting, filling (co-working) and not-co-working.

Runs by hand, never in CI:

  1. generate   random co-working / non-co-working episodes as scenario files, simulated with
                `sitecap simulate` (train seeds 1-12, held-out seeds 101-103); v2 adds random
                fixed-camera close views of robot arms (train seeds 1-48, held-out 101-103)
                and the shipped `cobot` scenario, seed 101 (validation only);
  2. train      features from the annotation layers' boxes and relations, a small MLP;
  3. export     ONNX (opset 17, dynamic batch) and the model card with Recall@5 on the held-out
                episodes.

  python models/train/relation.py all --version v1 --work /tmp/relation --out models/relation/v1
  python models/train/relation.py all --version v2 --work /tmp/relation --out models/relation/v2
  python models/train/relation.py score --version v2 --work /tmp/relation --model models/relation/v1/model.onnx

v1 trains on the UAV episodes only, exactly as it always did; v2 on both kinds. `score`
prints a model's numbers on v2's validation sets (held-out episodes of both kinds, cobot 101).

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

import scenes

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
# v2 only: random fixed-camera close views of robot arms (`fixed_scenario`), and the shipped
# cobot scenario as an extra validation row. The episodes are rendered small: every feature
# is a ratio of box sizes or a box centre over the image size, and the simulator's boxes
# are exact projections, so the resolution does not change them.
FIXED_TRAIN_SEEDS = list(range(1, 49))
FIXED_TEST_SEEDS = [101, 102, 103]
FIXED_SIZE = (640, 360)
COBOT_SEED = 101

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


# ----------------------------------------------------------------------------- v2: fixed close views

def _rotation(yaw, tilt):
    """World-to-camera rotation, as simulate/src/camera.rs (rows: camera x right, y down, z forward)."""
    sy, cy = math.sin(yaw), math.cos(yaw)
    st, ct = math.sin(tilt), math.cos(tilt)
    return [[sy, -cy, 0.0], [-cy * ct, -sy * ct, -st], [cy * st, sy * st, -ct]]


class _Cam:
    """A camera at (0, 0, h), for placing entities where they are seen."""

    def __init__(self, h, yaw_deg, tilt_deg, hfov_deg, width, height):
        self.h, self.width, self.height = h, width, height
        self.r = _rotation(math.radians(yaw_deg), math.radians(tilt_deg))
        self.f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)

    def ray_to_ground(self, u, v):
        dc = ((u - self.width / 2.0) / self.f, (v - self.height / 2.0) / self.f, 1.0)
        d = [sum(self.r[j][i] * dc[j] for j in range(3)) for i in range(3)]
        if d[2] >= -1e-9:
            return None
        s = -self.h / d[2]
        return s * d[0], s * d[1]

    def project(self, p):
        q = [sum(self.r[i][j] * (p[j] - (0.0, 0.0, self.h)[j]) for j in range(3)) for i in range(3)]
        if q[2] <= 1e-6:
            return None
        return self.f * q[0] / q[2] + self.width / 2.0, self.f * q[1] / q[2] + self.height / 2.0

    def sees(self, x, y, top=1.8, margin=0.03):
        """Feet and a point `top` m above them both inside the image (with a margin)."""
        mu, mv = margin * self.width, margin * self.height
        for z in (0.0, top):
            p = self.project((x, y, z))
            if p is None or not (mu <= p[0] <= self.width - mu and mv <= p[1] <= self.height - mv):
                return False
        return True


def fixed_scenario(seed, duration=60.0):
    """A fixed close camera (cobot or cctv, 2-6 m up, aimed 3-14 m away, hfov 45-80 degrees,
    random heading) looking at one or two robot arms (random `arm` parameters, sweeping
    towards their work place); beside an arm, in turn, co-workers bending, reaching, lifting
    or standing at 0.7-1.5 m and facing it (adjusting or filling, rarely guiding, i.e. hand
    guiding; the boxes cannot tell these apart; each spell its own track, as in cobot.toml);
    and workers who are not co-working: walking past or through an arm's zone, standing or
    working apart (2.5-10 m), or standing just inside the zone (1.8-2.5 m)."""
    rng = random.Random(7_000_001 * seed + 29)
    width, height = FIXED_SIZE
    while True:
        kind = rng.choice(["cobot", "cctv"])
        h = rng.uniform(2.0, 6.0)
        hfov = rng.uniform(45.0, 80.0)
        yaw = rng.uniform(-180.0, 180.0)
        tilt = math.degrees(math.atan2(rng.uniform(3.0, 14.0), h)) + rng.uniform(-5.0, 5.0)
        if not 30.0 <= tilt <= 85.0:
            continue
        cam = _Cam(h, yaw, tilt, hfov, width, height)
        # Every image corner must look at the ground within 45 m (the simulator refuses a sky).
        corners = [cam.ray_to_ground(u, v) for u, v in [(0, 0), (width, 0), (width, height), (0, height)]]
        if any(c is None or math.hypot(*c) > 45.0 for c in corners):
            continue
        g = cam.ray_to_ground(rng.uniform(0.3, 0.7) * width, rng.uniform(0.4, 0.8) * height)
        if g is not None and math.hypot(*g) < 25.0 and cam.sees(*g, top=2.0):
            break

    def seen_near(cx, cy, rmin, rmax, tries=60):
        for _ in range(tries):
            a, r = rng.uniform(0, 2 * math.pi), rng.uniform(rmin, rmax)
            p = (cx + r * math.cos(a), cy + r * math.sin(a))
            if cam.sees(*p):
                return p, a
        return None, None

    def visible_point(tries=200):
        for _ in range(tries):
            p = cam.ray_to_ground(rng.uniform(0.05, 0.95) * width, rng.uniform(0.2, 0.98) * height)
            if p is not None and cam.sees(*p):
                return p
        return None

    arms = [g]
    if rng.random() < 0.35:
        p, _ = seen_near(g[0], g[1], 3.0, 6.0)
        if p is not None:
            arms.append(p)
    ents, rels = [], []
    next_worker = 1
    for k, (ax, ay) in enumerate(arms):
        aid = 50 + k
        spot, a = seen_near(ax, ay, 0.7, 1.5)
        working = spot is not None and rng.random() < 0.85
        side = math.degrees(a) if spot is not None else rng.uniform(-180, 180)
        ents.append({"id": aid, "class": "robot", "path_m": [(ax, ay)],
                     "heading_deg": side + rng.uniform(-60.0, 60.0),
                     "arm": {"moving_mass_kg": rng.uniform(10.0, 40.0), "payload_kg": rng.uniform(0.0, 5.0),
                             "links_m": [rng.uniform(0.4, 0.8), rng.uniform(0.35, 0.7)],
                             "base_height_m": rng.uniform(0.6, 1.1), "sweep_deg_s": rng.uniform(20.0, 70.0),
                             "sweep_half_deg": rng.uniform(30.0, 90.0)}})
        if not working:
            continue
        t = rng.choice([0.0, 0.0, rng.uniform(0.0, 8.0)])
        while t < duration - 4.0:
            end = min(duration, t + rng.uniform(6.0, 15.0))
            if rng.random() < 0.3:
                p, a2 = seen_near(ax, ay, 0.7, 1.5)
                if p is not None:
                    spot, a = p, a2
            x, y = spot[0] + rng.uniform(-0.15, 0.15), spot[1] + rng.uniform(-0.15, 0.15)
            w = {"id": next_worker, "class": "worker", "path_m": [(x, y)],
                 "heading_deg": math.degrees(a) + 180.0 + rng.uniform(-40.0, 40.0),
                 "action": rng.choices(["bend", "reach", "lift", "stand"], [1.0, 1.0, 1.0, 0.4])[0]}
            if t > 0:
                w["start_s"] = t
            if end < duration:
                w["end_s"] = end
            ents.append(w)
            rels.append({"subject": next_worker, "object": aid, "from_s": t, "to_s": end,
                         "relation": rng.choices(["adjusting", "filling", "guiding"], [1.0, 1.0, 0.2])[0]})
            next_worker += 1
            t = end + rng.choice([0.0, rng.uniform(1.0, 5.0)])
    for _ in range(rng.randint(2, 5)):
        u = rng.random()
        start = rng.uniform(0.0, duration - 8.0)
        ax, ay = rng.choice(arms)
        if u < 0.45:
            pts = [visible_point() for _ in range(rng.randint(2, 4))]
            if rng.random() < 0.4:
                p, _ = seen_near(ax, ay, 0.6, 1.5)
                pts.insert(1, p)
            pts = [p for p in pts if p is not None]
            if len(pts) < 2:
                continue
            speed = rng.uniform(0.6, 1.6)
            length = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
            end = min(duration, start + length / speed)
            if end - start < 2.0:
                continue
            w = {"path_m": pts, "speed_m_s": speed,
                 "action": rng.choices(["walk", "mocap:131_01", "mocap:131_02"], [0.6, 0.2, 0.2])[0]}
        elif u < 0.8:
            p = None
            for _ in range(60):
                q = visible_point()
                if q is not None and all(2.5 <= math.dist(q, m) <= 10.0 for m in arms):
                    p = q
                    break
            if p is None:
                continue
            end = min(duration, start + rng.uniform(8.0, 30.0))
            w = {"path_m": [p], "heading_deg": rng.uniform(-180.0, 180.0),
                 "action": rng.choices(["stand", "bend", "reach", "lift"], [1.5, 0.5, 0.5, 0.5])[0]}
        else:
            p, _ = seen_near(ax, ay, 1.8, 2.5)
            if p is None:
                continue
            end = min(duration, start + rng.uniform(5.0, 15.0))
            w = {"path_m": [p], "heading_deg": rng.uniform(-180.0, 180.0), "action": "stand"}
        w = {"id": next_worker, "class": "worker", **w}
        if start > 0:
            w["start_s"] = start
        if end < duration:
            w["end_s"] = end
        ents.append(w)
        next_worker += 1
    out = [scenes.fixed_camera_header(f"fixed-episodes-{seed}", "Random fixed-camera episodes beside robot arms (relation training, v2)", duration, 10.0, (width, height), ents,
                                      (kind, hfov, h, yaw, tilt))]
    for e in ents:
        out.extend(scenes.entity_lines(e))
    for r in rels:
        out.append("[[relations]]")
        out.append(f"subject = {r['subject']}\nobject = {r['object']}\nrelation = \"{r['relation']}\"")
        out.append(f"from_s = {r['from_s']:.3f}\nto_s = {r['to_s']:.3f}\n")
    return "\n".join(out)


def simulate(work, name, scenario, seed):
    """`sitecap simulate` into work/<name> once; files.txt lists the session and the layer."""
    done = os.path.join(work, name, "files.txt")
    if os.path.exists(done):
        return
    out = subprocess.run([SITECAP, "simulate", "--scenario", scenario, "--seed", str(seed),
                          "--out", os.path.join(work, name)],
                         check=True, capture_output=True, text=True).stdout
    open(done, "w").write(out)
    print(f"simulated {name}", file=sys.stderr)


def generate(work, version="v1"):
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
    if version == "v1":
        return
    for seed in FIXED_TRAIN_SEEDS + FIXED_TEST_SEEDS:
        scen = os.path.join(work, f"fixed-episodes-{seed}.toml")
        open(scen, "w").write(fixed_scenario(seed))
        simulate(work, f"fixed-sim-{seed}", scen, seed)
    simulate(work, f"cobot-sim-{COBOT_SEED}", "cobot", COBOT_SEED)


def uav_sources(seeds):
    return [(f"sim-{s}", 1280.0, 720.0) for s in seeds]


def fixed_sources(seeds):
    return [(f"fixed-sim-{s}", float(FIXED_SIZE[0]), float(FIXED_SIZE[1])) for s in seeds]


COBOT_SOURCES = [(f"cobot-sim-{COBOT_SEED}", 1280.0, 720.0)]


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


def dataset(work, sources):
    """Features and labels of every worker-machine pair of every frame; and per frame the
    pairs (for Recall@K). Sources are (folder under work, image width, image height)."""
    xs, ys, frames_idx = [], [], []
    for name, width, height in sources:
        gt = open(os.path.join(work, name, "files.txt")).read().split()[1]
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
                xs.append(features(hist[wid], hist[mid], mcls, width, height))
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


def scores(probs, ys, frames_idx):
    """Recall@5, accuracy over the four classes, co-working yes/no accuracy."""
    r5, n_true = recall_at_k(probs, ys, frames_idx, 5)
    cw_true, cw_pred = ys < 3, probs[:, 3] < 0.5
    return {"recall_at_5": r5, "co_working_triplets": n_true, "pairs": int(len(ys)),
            "accuracy": float((probs.argmax(1) == ys).mean()),
            "co_working_accuracy": float((cw_true == cw_pred).mean()),
            "co_working_pairs": int(cw_true.sum()),
            "co_working_missed": int((cw_true & ~cw_pred).sum()),
            "false_co_working": int((~cw_true & cw_pred).sum())}


def validation_sets(work):
    """v2's validation sets: (key, description, sources)."""
    return [("held_out", f"both kinds of episodes, seeds {TEST_SEEDS}", uav_sources(TEST_SEEDS) + fixed_sources(FIXED_TEST_SEEDS)),
            ("uav", f"UAV episodes, seeds {TEST_SEEDS}", uav_sources(TEST_SEEDS)),
            ("fixed", f"fixed-camera episodes, seeds {FIXED_TEST_SEEDS}", fixed_sources(FIXED_TEST_SEEDS)),
            ("cobot_101", f"shipped cobot scenario, seed {COBOT_SEED}", COBOT_SOURCES)]


def score(work, model):
    """A model's numbers on v2's validation sets, with onnxruntime."""
    import onnxruntime as ort
    sess = ort.InferenceSession(model, providers=["CPUExecutionProvider"])
    rows = {}
    for key, what, sources in validation_sets(work):
        x, y, f = dataset(work, sources)
        rows[key] = scores(sess.run(None, {"pair": x})[0], y, f)
        rows[key]["what"] = what
    return rows


def training_rows(n_pairs, counts, seed, epochs, wall, hardware):
    """The [training] rows both versions' cards share."""
    return f'''pairs = {n_pairs}
class_counts = {json.dumps([int(c) for c in counts])}
seed = {seed}
epochs = {epochs}
optimizer = "AdamW lr 3e-3, batch 256, class-weighted NLL (weights sqrt of inverse frequency)"
wall_time_s = {wall:.0f}
hardware = "{hardware}"'''


def validation_rows(pairs, triplets, r5, acc, cw_acc):
    """The held-out [validation] rows both versions' cards share."""
    return f'''pairs = {pairs}
co_working_triplets = {triplets}
recall_at_5 = {r5:.4f}          # seed (OnlyRel): 0.9063
accuracy = {acc:.4f}            # argmax over the four classes
co_working_accuracy = {cw_acc:.4f}   # p(co-working) >= 0.5 against co-working or not'''


def contract_toml():
    """The card's [input], [output] and [features] tables: the contract replay checks."""
    return f'''[input]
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
'''


def train(work, out, epochs, seed, version="v1"):
    import torch
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    np.random.seed(seed)
    if version == "v1":
        xtr, ytr, _ = dataset(work, uav_sources(TRAIN_SEEDS))
        xte, yte, fte = dataset(work, uav_sources(TEST_SEEDS))
    else:
        xu, yu, _ = dataset(work, uav_sources(TRAIN_SEEDS))
        xf, yf, _ = dataset(work, fixed_sources(FIXED_TRAIN_SEEDS))
        xtr, ytr = np.concatenate([xu, xf]), np.concatenate([yu, yf])
        xte, yte, fte = dataset(work, uav_sources(TEST_SEEDS) + fixed_sources(FIXED_TEST_SEEDS))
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
    if version != "v1":
        rows = score(work, onnx_path)
        assert abs(rows["held_out"]["recall_at_5"] - r5) < 1e-9
        v1 = os.path.join(ROOT, "models/relation/v1/model.onnx")
        base = score(work, v1) if os.path.exists(v1) else None
        card = card_v2(sha, os.path.getsize(onnx_path), xtr, ytr, counts, seed, epochs, wall, rows, base)
        open(os.path.join(out, "card.toml"), "w").write(card)
        print(json.dumps({"wall_s": wall, "train_pairs": len(xtr), **rows}, indent=1))
        return
    card = f'''name = "relation"
version = "v1"
sha256 = "{sha}"
task = "relate"
description = "sitecap reference worker-machine relation classifier v1 (the seed's OnlyRel setting: boxes, machine class and 1 s of motion in; p(relation) out): an MLP 20-64-64-4 with the feature standardization inside the graph"
classes = {json.dumps(RELATIONS)}
trained_by = "models/train/relation.py"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

{contract_toml()}
[training]
data = "random co-working and non-co-working episodes (models/train/relation.py generate), simulated by sitecap simulate, ground-truth boxes and relations of every worker-machine pair and frame"
train_seeds = {json.dumps(TRAIN_SEEDS)}
{training_rows(len(xtr), counts, seed, epochs, wall, "this 2-core machine, CPU")}

[validation]
held_out = "episodes of seeds {TEST_SEEDS} (never used in training), ground-truth boxes"
{validation_rows(len(xte), n_true, r5, acc, cw_acc)}
'''
    open(os.path.join(out, "card.toml"), "w").write(card)
    print(json.dumps({"recall_at_5": r5, "accuracy": acc, "co_working_accuracy": cw_acc,
                      "train_pairs": len(xtr), "test_pairs": len(xte), "wall_s": wall}))


def card_v2(sha, size, xtr, ytr, counts, seed, epochs, wall, rows, base=None):
    held, uav, fixed, cobot = rows["held_out"], rows["uav"], rows["fixed"], rows["cobot_101"]
    row = lambda r: (f'{{ pairs = {r["pairs"]}, co_working_triplets = {r["co_working_triplets"]}, '
                     f'recall_at_5 = {r["recall_at_5"]:.4f}, accuracy = {r["accuracy"]:.4f}, '
                     f'co_working_accuracy = {r["co_working_accuracy"]:.4f}, co_working_pairs = {r["co_working_pairs"]}, '
                     f'co_working_missed = {r["co_working_missed"]}, false_co_working = {r["false_co_working"]} }}')
    return f'''name = "relation"
version = "v2"
sha256 = "{sha}"
task = "relate"
description = "sitecap reference worker-machine relation classifier v2 (the seed's OnlyRel setting: boxes, machine class and 1 s of motion in; p(relation) out): an MLP 20-64-64-4 with the feature standardization inside the graph; v1's architecture and features, also trained on fixed close views of robot arms"
classes = {json.dumps(RELATIONS)}
trained_by = "models/train/relation.py (--version v2)"
size_bytes = {size}
opset = 17

{contract_toml()}
[training]
data = "v1's random UAV co-working and non-co-working episodes (models/train/relation.py generate), plus random fixed-camera episodes (fixed_scenario: a cobot or cctv camera 2-6 m up aimed 3-14 m away, hfov 45-80 degrees, random heading, 60 s, one or two robot arms with random arm parameters; co-workers bending, reaching, lifting or standing 0.7-1.5 m beside an arm, facing it, adjusting or filling (guiding, i.e. hand guiding, rarely), each spell its own track; others walking past or through an arm's zone, standing or working 2.5-10 m away, or standing 1.8-2.5 m from an arm; rendered at {FIXED_SIZE[0]}x{FIXED_SIZE[1]}: the features do not depend on the resolution), simulated by sitecap simulate, ground-truth boxes and relations of every worker-machine pair and frame"
train_seeds = {json.dumps(TRAIN_SEEDS)}
fixed_train_seeds = {json.dumps(FIXED_TRAIN_SEEDS)}
{training_rows(len(xtr), counts, seed, epochs, wall, "this 2-core machine, CPU, 1 thread")}

[validation]
held_out = "episodes of seeds {TEST_SEEDS} of both generators (UAV and fixed-camera; never used in training), ground-truth boxes"
{validation_rows(held["pairs"], held["co_working_triplets"], held["recall_at_5"], held["accuracy"], held["co_working_accuracy"])}

[validation.by_kind]            # the same held-out episodes, by generator
uav = {row(uav)}
fixed = {row(fixed)}

[validation.cobot_101]          # the shipped cobot scenario, seed {COBOT_SEED} (never used in training), its annotation layer's boxes and relations
pairs = {cobot["pairs"]}
co_working_pairs = {cobot["co_working_pairs"]}
co_working_accuracy = {cobot["co_working_accuracy"]:.4f}   # p(co-working) >= 0.5 against co-working or not
co_working_missed = {cobot["co_working_missed"]}
false_co_working = {cobot["false_co_working"]}
recall_at_5 = {cobot["recall_at_5"]:.4f}
accuracy = {cobot["accuracy"]:.4f}
''' + ("" if base is None else f'''
[validation.v1_on_the_same]     # relation@v1 scored on the same sets, for comparison
held_out = {row(base["held_out"])}
uav = {row(base["uav"])}
fixed = {row(base["fixed"])}
cobot_101 = {row(base["cobot_101"])}
''')


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["generate", "train", "all", "score"])
    ap.add_argument("--version", choices=["v1", "v2"], default="v1",
                    help="v1: UAV episodes only (as v1 was trained); v2: also fixed-camera robot-arm episodes")
    ap.add_argument("--work", default="/tmp/sitecap-relation")
    ap.add_argument("--out", default=None, help="default models/relation/<version>")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--model", help="score: the ONNX file to score on v2's validation sets")
    a = ap.parse_args()
    out = a.out or os.path.join(ROOT, "models/relation", a.version)
    if a.what in ("generate", "all"):
        generate(a.work, a.version)
    if a.what in ("train", "all"):
        train(a.work, out, a.epochs, a.seed, a.version)
    if a.what == "score":
        generate(a.work, "v2")
        rows = score(a.work, a.model or os.path.join(out, "model.onnx"))
        print("| set | pairs | Recall@5 | accuracy | co-working accuracy | co-working missed | false co-working |")
        print("|---|---|---|---|---|---|---|")
        for r in rows.values():
            print(f"| {r['what']} | {r['pairs']} | {r['recall_at_5']:.4f} | {r['accuracy']:.4f} | "
                  f"{r['co_working_accuracy']:.4f} | {r['co_working_missed']}/{r['co_working_pairs']} | {r['false_co_working']} |")


if __name__ == "__main__":
    main()
