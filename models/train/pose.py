#!/usr/bin/env python3
"""Reference 2D->3D pose lifter (`pose@v1`): a causal VideoPose3D-style temporal
convolutional network. 27 frames of a worker's 17 Human3.6M keypoints (pixels) in, the 17
joints of the LAST frame out, in metres, root-relative (pelvis = 0), camera axes (x right,
y down, z forward); replay can run it online in frame order.

Runs by hand, never in CI:

  1. generate   random fixed-camera (cctv / cobot) scenarios of workers doing procedural
                actions (stand, walk, bend, reach, lift) and CMU motion capture (131_01,
                131_02; the hop 131_03 only in validation), simulated with `sitecap simulate`
                at 320x180 (only the annotation layer is used; about 1 s a scenario), and
                their poses cached as .npz; train seeds 1-80, held-out seeds 101-112;
  2. train      the network on the training seeds (noise and flip augmentation), seeded;
  3. export     ONNX (opset 17, dynamic batch), onnxruntime checked against PyTorch;
  4. evaluate   the exported model through onnxruntime on the held-out seeds, MPJPE and
                P-MPJPE by `sitecap metrics pose --json`, overall and per action, and the card.

  python models/train/pose.py all --work /tmp/pose --out models/pose/v1

Needs a Python with torch, onnx, onnxruntime, numpy, mcap==1.6.0, mcap-protobuf-support, and
a built sitecap (target/release/sitecap, or $CARGO_TARGET_DIR/release/sitecap). Everything
is seeded and runs on 1 thread, so a rerun gives the same model.

Input normalization (the contract; replay computes exactly this), per window: take the LAST
frame's keypoints; subtract its pelvis (joint 0) from every keypoint of every frame, and
divide by h = max(y) - min(y) over the last frame's 17 keypoints (pixels; at least 1). Frames
before the first frame of a track (fewer than 27 so far) repeat that first frame.
"""
import argparse
import glob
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

JOINTS = ["pelvis", "right_hip", "right_knee", "right_ankle", "left_hip", "left_knee", "left_ankle",
          "spine", "thorax", "neck", "head", "left_shoulder", "left_elbow", "left_wrist",
          "right_shoulder", "right_elbow", "right_wrist"]
# Horizontal flip: joint i takes the place of FLIP[i].
FLIP = [0, 4, 5, 6, 1, 2, 3, 7, 8, 9, 10, 14, 15, 16, 11, 12, 13]
WINDOW = 27            # receptive field (--receptive-field): kernel 3, dilations 1, 3, 9 (81: and 27)
FPS = 10.0
WIDTH, HEIGHT = 320, 180   # normalized inputs do not depend on the resolution (same field of view)
DURATION_S = 60.0
TRAIN_SEEDS = list(range(1, 81))
TEST_SEEDS = list(range(101, 113))
HELD_OUT_CLIP = "mocap:131_03"
TRAIN_ACTIONS = [("stand", 1.0), ("walk", 2.0), ("bend", 1.5), ("reach", 1.5), ("lift", 1.5),
                 ("mocap:131_01", 2.0), ("mocap:131_02", 2.0)]
TEST_ACTIONS = TRAIN_ACTIONS + [(HELD_OUT_CLIP, 4.0)]
NORMALIZATION = ("per window: subtract the last frame's pelvis (joint 0) 2D position from every keypoint "
                 "of every frame, divide by h = max(y) - min(y) over the last frame's 17 keypoints in pixels "
                 "(h at least 1); oldest frame first; frames before a track's first frame repeat its first frame")


# ----------------------------------------------------------------------------- scenarios

def rotation(yaw, tilt):
    """World-to-camera rotation, as simulate/src/camera.rs (rows: camera x right, y down, z forward)."""
    sy, cy = math.sin(yaw), math.cos(yaw)
    st, ct = math.sin(tilt), math.cos(tilt)
    return np.array([[sy, -cy, 0.0], [-cy * ct, -sy * ct, -st], [cy * st, sy * st, -ct]])


class Cam:
    def __init__(self, pos, yaw_deg, tilt_deg, hfov_deg):
        self.c = np.array(pos, float)
        self.r = rotation(math.radians(yaw_deg), math.radians(tilt_deg))
        self.f = (WIDTH / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)

    def ray_to_ground(self, u, v):
        d = self.r.T @ np.array([(u - WIDTH / 2.0) / self.f, (v - HEIGHT / 2.0) / self.f, 1.0])
        if d[2] >= -1e-9:
            return None
        s = -self.c[2] / d[2]
        return self.c[0] + s * d[0], self.c[1] + s * d[1]

    def project(self, p):
        q = self.r @ (np.array(p, float) - self.c)
        if q[2] <= 1e-6:
            return None
        return self.f * q[0] / q[2] + WIDTH / 2.0, self.f * q[1] / q[2] + HEIGHT / 2.0

    def sees_person_at(self, x, y, margin=0.06):
        """Feet and a head top 1.8 m up both inside the image (with a margin)."""
        mu, mv = margin * WIDTH, margin * HEIGHT
        for z in (0.0, 1.8):
            p = self.project((x, y, z))
            if p is None or not (mu <= p[0] <= WIDTH - mu and mv <= p[1] <= HEIGHT - mv):
                return False
        return True


def camera_ok(h, yaw, tilt, hfov, max_reach=45.0):
    """Every image corner looks at the ground within max_reach metres of the camera."""
    cam = Cam((0.0, 0.0, h), yaw, tilt, hfov)
    for u, v in [(0, 0), (WIDTH, 0), (WIDTH, HEIGHT), (0, HEIGHT), (WIDTH / 2, 0)]:
        g = cam.ray_to_ground(u, v)
        if g is None or math.hypot(*g) > max_reach:
            return False
    return True


def scenario(seed, held_out):
    """A fixed camera 2-6 m up watching 10-16 workers come and go over 60 s, each doing one
    action, standing (procedural actions, and some mocap clips on the spot) or walking along
    a 2-6 point path at a random speed (walk and the mocap clips). Every waypoint is one
    where a 1.8 m tall person is wholly in the image."""
    rng = random.Random(1_000_003 * seed + 17)
    actions = TEST_ACTIONS if held_out else TRAIN_ACTIONS
    while True:
        kind = rng.choice(["cctv", "cobot"])
        h = rng.uniform(2.0, 6.0)
        hfov = rng.uniform(45.0, 80.0)
        yaw = rng.uniform(-180.0, 180.0)
        # Aim at a point 4-20 m away on the ground, give or take a few degrees.
        tilt = math.degrees(math.atan2(rng.uniform(4.0, 20.0), h)) + rng.uniform(-5.0, 5.0)
        if not (30.0 <= tilt <= 85.0 and camera_ok(h, yaw, tilt, hfov)):
            continue
        cam = Cam((0.0, 0.0, h), yaw, tilt, hfov)

        def visible_point():
            for _ in range(200):
                g = cam.ray_to_ground(rng.uniform(0.1, 0.9) * WIDTH, rng.uniform(0.3, 0.97) * HEIGHT)
                if g is not None and cam.sees_person_at(*g):
                    return g
            return None

        if visible_point() is not None:
            break
    ents = []
    for eid in range(1, rng.randint(10, 16) + 1):
        names, weights = zip(*actions)
        action = rng.choices(names, weights)[0]
        moving = action == "walk" or (action.startswith("mocap:") and rng.random() < 0.7)
        pts = [visible_point() for _ in range(rng.randint(2, 6) if moving else 1)]
        pts = [p for p in pts if p is not None]
        if not pts:
            continue
        start = rng.uniform(0.0, DURATION_S - 10.0)
        e = {"id": eid, "class": "worker", "path_m": pts, "action": action,
             "start_s": start, "end_s": min(DURATION_S, start + rng.uniform(10.0, 30.0))}
        if len(pts) > 1:
            e["speed_m_s"] = rng.uniform(0.6, 1.6)
            # Leave when the path ends (a worker at the end of its path would stand still).
            length = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
            e["end_s"] = min(e["end_s"], start + length / e["speed_m_s"])
            if e["end_s"] - start < 3.0:
                continue
        else:
            e["heading_deg"] = rng.uniform(-180.0, 180.0)
        ents.append(e)
    out = [scenes.fixed_camera_header(f"pose-{seed}", f"Random fixed-camera pose scenario (pose lifter {'validation' if held_out else 'training'})", DURATION_S, FPS, (WIDTH, HEIGHT), ents,
                                      (kind, hfov, h, yaw, tilt))]
    for e in ents:
        out.extend(scenes.entity_lines(e))
    return "\n".join(out)


def read_poses(gt_path):
    """Per track: frame indices, 2D keypoints (pixels), 3D joints (camera frame, m), actions."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    tracks = {}
    with open(gt_path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, _, d in r.iter_decoded_messages():
            if not channel.topic.endswith("/poses"):
                continue
            for p in d.poses:
                if len(p.keypoints_2d) != 17 or len(p.joints_3d) != 17:
                    continue
                t = tracks.setdefault(p.track_id, ([], [], [], []))
                t[0].append(d.frame.frame_index)
                t[1].append([(k.x, k.y) for k in p.keypoints_2d])
                t[2].append([(j.x, j.y, j.z) for j in p.joints_3d])
                t[3].append(p.action)
    return tracks


def generate(work, seeds=None):
    os.makedirs(work, exist_ok=True)
    seeds = seeds or TRAIN_SEEDS + TEST_SEEDS
    started = time.time()
    for seed in seeds:
        npz = os.path.join(work, f"poses-{seed}.npz")
        if os.path.exists(npz):
            continue
        held_out = seed in TEST_SEEDS
        scen = os.path.join(work, f"pose-{seed}.toml")
        open(scen, "w").write(scenario(seed, held_out))
        sim = os.path.join(work, f"sim-{seed}")
        res = json.loads(subprocess.run([SITECAP, "simulate", "--scenario", scen, "--seed", str(seed),
                                         "--out", sim, "--json", "--skip-existing"],
                                        check=True, capture_output=True, text=True).stdout.splitlines()[0])
        tracks = read_poses(res["annotations"])
        arrays = {}
        for tid, (fr, kp, j3, act) in sorted(tracks.items()):
            arrays[f"t{tid}_frames"] = np.array(fr, np.int64)
            arrays[f"t{tid}_kp"] = np.array(kp, np.float64)
            arrays[f"t{tid}_j3d"] = np.array(j3, np.float64)
            arrays[f"t{tid}_action"] = np.array(act)
        np.savez_compressed(npz, **arrays)
        # The session (the rendered images) is not needed again.
        for p in glob.glob(os.path.join(sim, "*.mcap")):
            if not p.endswith(".gt.mcap"):
                os.remove(p)
        print(f"simulated pose scenario {seed} ({'held out' if held_out else 'train'}): "
              f"{res.get('frames')} frames, {len(tracks)} tracks, {time.time() - started:.0f} s so far",
              file=sys.stderr)


# ----------------------------------------------------------------------------- data

def load(work, seeds):
    """Every valid frame of every track (all 17 keypoints in the image, in front of the
    camera), flattened, and each frame's 27-frame window as indices into the flat arrays
    (runs of consecutive valid frames; before a run's first frame, its first frame)."""
    kps, j3s, actions, seqs, wins = [], [], [], [], []
    n = 0
    for seed in seeds:
        z = np.load(os.path.join(work, f"poses-{seed}.npz"))
        tids = sorted(int(k[1:].split("_")[0]) for k in z.files if k.endswith("_frames"))
        for tid in tids:
            fr, kp, j3 = z[f"t{tid}_frames"], z[f"t{tid}_kp"], z[f"t{tid}_j3d"]
            act = z[f"t{tid}_action"]
            ok = (np.isfinite(kp).all((1, 2)) & np.isfinite(j3).all((1, 2)) & (j3[:, :, 2] > 0.1).all(1)
                  & (kp[:, :, 0] >= 0).all(1) & (kp[:, :, 0] <= WIDTH).all(1)
                  & (kp[:, :, 1] >= 0).all(1) & (kp[:, :, 1] <= HEIGHT).all(1))
            i = 0
            while i < len(fr):
                if not ok[i]:
                    i += 1
                    continue
                j = i
                while j + 1 < len(fr) and ok[j + 1] and fr[j + 1] == fr[j] + 1:
                    j += 1
                m = j - i + 1
                kps.append(kp[i:j + 1])
                j3s.append(j3[i:j + 1])
                actions += list(act[i:j + 1])
                seqs += [f"{seed}:{tid}"] * m
                local = np.arange(m)[:, None] + np.arange(-WINDOW + 1, 1)[None, :]
                wins.append(n + np.maximum(local, 0))
                n += m
                i = j + 1
    return {"kp": np.concatenate(kps).astype(np.float32), "j3d": np.concatenate(j3s).astype(np.float32),
            "action": np.array(actions), "seq": np.array(seqs), "win": np.concatenate(wins).astype(np.int64)}


def normalize(win):
    """The contract's normalization: win [..., 27, 17, 2] pixels -> normalized (numpy or torch)."""
    last = win[..., -1, :, :]
    root = last[..., 0:1, :]
    ys = last[..., 1]
    if isinstance(win, np.ndarray):
        h = np.maximum(ys.max(-1) - ys.min(-1), 1.0)
    else:
        h = (ys.max(-1).values - ys.min(-1).values).clamp(min=1.0)
    return (win - root[..., None, :, :]) / h[..., None, None, None]


def heights(kp):
    return np.maximum(kp[..., 1].max(-1) - kp[..., 1].min(-1), 1.0)


def inputs(data, idx, noise=0.0, seed=0):
    """Normalized windows of the frames idx; with noise, Gaussian keypoint noise of
    noise x the last frame's height (fixed seed) before normalizing."""
    win = data["kp"][data["win"][idx]]
    if noise > 0:
        rng = np.random.default_rng(seed)
        h = heights(data["kp"][idx])
        win = win + rng.standard_normal(win.shape).astype(np.float32) * (noise * h)[:, None, None, None]
    return normalize(win).astype(np.float32)


def targets(data, idx):
    j = data["j3d"][idx]
    return (j - j[:, 0:1]).astype(np.float32)


# ----------------------------------------------------------------------------- network

def blocks_for(window):
    """Residual blocks after the first layer for a receptive field of 3^k frames: k - 1."""
    k = round(math.log(window, 3))
    if 3 ** k != window or k < 2:
        sys.exit(f"pose.py: the receptive field must be a power of 3 of at least 9 (27, 81, ...), not {window}")
    return k - 1


def dilations(window):
    return ", ".join(str(3 ** i) for i in range(blocks_for(window) + 1))


def build_net(channels=256, dropout=0.25):
    import torch
    from torch import nn

    class Block(nn.Module):
        """A residual block: 3-tap temporal convolution, 1x1 convolution, BatchNorm, ReLU,
        dropout. Written in VideoPose3D's single-output form: stride 3 over the previous
        layer's frames is the dilated convolution evaluated only where the last frame needs
        it (dilation 3 for the first block, 9 for the second)."""

        def __init__(self, c):
            super().__init__()
            self.conv = nn.Conv1d(c, c, 3, stride=3, bias=False)
            self.bn = nn.BatchNorm1d(c, momentum=0.1)
            self.fc = nn.Conv1d(c, c, 1, bias=False)
            self.bn2 = nn.BatchNorm1d(c, momentum=0.1)
            self.drop = nn.Dropout(dropout)

        def forward(self, x):
            # Causal: the residual is the newest of each three frames.
            res = x[:, :, 2::3]
            x = self.drop(torch.relu(self.bn(self.conv(x))))
            x = self.drop(torch.relu(self.bn2(self.fc(x))))
            return res + x

    class Lifter(nn.Module):
        """[B, 27, 17, 2] normalized keypoints -> [B, 17, 3] root-relative joints (m)."""

        def __init__(self):
            super().__init__()
            # 27 frames -> 9 (frames 0-2, 3-5, ..., 24-26) -> 3 -> 1 (the last frame).
            self.expand = nn.Conv1d(34, channels, 3, stride=3, bias=False)
            self.bn = nn.BatchNorm1d(channels, momentum=0.1)
            self.drop = nn.Dropout(dropout)
            # One block per further factor of 3: 27 frames two, 81 three.
            self.blocks = nn.ModuleList([Block(channels) for _ in range(blocks_for(WINDOW))])
            self.shrink = nn.Conv1d(channels, 16 * 3, 1)

        def forward(self, keypoints):
            b = keypoints.shape[0]
            x = keypoints.reshape(b, WINDOW, 34).transpose(1, 2)
            x = self.drop(torch.relu(self.bn(self.expand(x))))
            for blk in self.blocks:
                x = blk(x)
            y = self.shrink(x).reshape(b, 16, 3)
            # The pelvis is the origin: exactly zero.
            return torch.cat([torch.zeros_like(y[:, :1]), y], dim=1)

    return Lifter()


# ----------------------------------------------------------------------------- train

def train(work, out_ckpt, epochs, seed, batch=1024):
    import torch
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(seed)
    data = load(work, TRAIN_SEEDS)
    test = load(work, TEST_SEEDS)
    assert not (set(data["action"]) & {HELD_OUT_CLIP}), "the held-out clip is in the training data"
    n = len(data["kp"])
    print(f"training frames {n}, held-out frames {len(test['kp'])}", file=sys.stderr)
    net = build_net()
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, amsgrad=True)
    decay = 0.03 ** (1.0 / max(epochs - 1, 1))   # lr 1e-3 down to 3e-5 over the epochs
    flip = torch.tensor(FLIP)
    kp_all, j3_all, win_all = data["kp"], data["j3d"], data["win"]
    h_all = heights(kp_all)
    tidx = np.linspace(0, len(test["kp"]) - 1, 4000).astype(np.int64)
    tx, ty = torch.tensor(inputs(test, tidx)), torch.tensor(targets(test, tidx))
    log = []
    started = time.time()
    for epoch in range(epochs):
        net.train()
        for g in opt.param_groups:
            g["lr"] = 1e-3 * decay ** epoch
        perm = rng.permutation(n)
        total, count = 0.0, 0
        for b0 in range(0, n - batch + 1, batch):
            idx = perm[b0:b0 + batch]
            win = kp_all[win_all[idx]]                                    # [B, 27, 17, 2] px
            # Keypoint noise: sigma uniform in [0, 4%] of the person's height, every frame.
            sigma = rng.uniform(0.0, 0.04, size=len(idx)).astype(np.float32) * h_all[idx]
            win = win + rng.standard_normal(win.shape).astype(np.float32) * sigma[:, None, None, None]
            x = torch.from_numpy(normalize(win).astype(np.float32))
            j = j3_all[idx]
            y = torch.from_numpy((j - j[:, 0:1]).astype(np.float32))
            # Horizontal flip of half the batch: negate x, swap left and right.
            fl = torch.from_numpy(rng.random(len(idx)) < 0.5)
            sign = torch.tensor([-1.0, 1.0])
            x = torch.where(fl[:, None, None, None], x[:, :, flip] * sign, x)
            y = torch.where(fl[:, None, None], y[:, flip] * torch.tensor([-1.0, 1.0, 1.0]), y)
            loss = (net(x) - y).norm(dim=-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
            count += len(idx)
        net.eval()
        with torch.no_grad():
            val = (net(tx) - ty).norm(dim=-1).mean().item()
        log.append({"epoch": epoch + 1, "train_mpjpe_mm": 1000 * total / count, "heldout_sample_mpjpe_mm": 1000 * val,
                    "wall_s": time.time() - started})
        print(json.dumps(log[-1]), file=sys.stderr)
    wall = time.time() - started
    os.makedirs(os.path.dirname(out_ckpt), exist_ok=True)
    torch.save({"state": net.state_dict(), "window": WINDOW, "epochs": epochs, "seed": seed, "batch": batch, "wall_s": wall,
                "params": params, "train_frames": n, "log": log,
                "train_sequences": int(len(set(data["seq"])))}, out_ckpt)
    return out_ckpt


# ----------------------------------------------------------------------------- export

def export(ckpt_path, onnx_path, work):
    import torch
    import onnxruntime as ort
    torch.set_num_threads(1)
    ck = torch.load(ckpt_path, weights_only=False)
    if ck.get("window", 27) != WINDOW:
        sys.exit(f"pose.py: {ckpt_path} was trained with --receptive-field {ck.get('window', 27)}")
    net = build_net()
    net.load_state_dict(ck["state"])
    net.eval()
    os.makedirs(os.path.dirname(onnx_path), exist_ok=True)
    torch.onnx.export(net, torch.zeros(1, WINDOW, 17, 2), onnx_path, input_names=["keypoints"],
                      output_names=["joints"], dynamic_axes={"keypoints": {0: "batch"}, "joints": {0: "batch"}},
                      opset_version=17, dynamo=False)
    test = load(work, TEST_SEEDS)
    idx = np.linspace(0, len(test["kp"]) - 1, 256).astype(np.int64)
    x = inputs(test, idx)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = net(torch.tensor(x)).numpy()
    got = sess.run(None, {"keypoints": x})[0]
    diff = float(np.abs(got - ref).max())
    assert got.shape == (256, 17, 3) and diff < 1e-4, f"onnxruntime and torch disagree: {diff}"
    one = sess.run(None, {"keypoints": x[:1]})[0]
    assert np.abs(one - ref[:1]).max() < 1e-4
    zero = sess.run(None, {"keypoints": np.zeros((3, WINDOW, 17, 2), np.float32)})[0]
    assert np.isfinite(zero).all(), "all-zero input gives a non-finite output"
    assert (zero[:, 0] == 0).all()
    print(f"exported {onnx_path}: onnxruntime vs torch max abs difference {diff:.2e} m", file=sys.stderr)
    json.dump({"onnx": onnx_path, "max_abs_diff_m": diff}, open(os.path.join(work, "export.json"), "w"))
    return diff


# ----------------------------------------------------------------------------- evaluate

def sitecap_pose(gt, pred, tmp, name):
    g, p = os.path.join(tmp, f"{name}-gt.npy"), os.path.join(tmp, f"{name}-pred.npy")
    np.save(g, gt.astype(np.float32))
    np.save(p, pred.astype(np.float32))
    out = subprocess.run([SITECAP, "metrics", "pose", "--gt", g, "--pred", p, "--unit", "m", "--json"],
                         check=True, capture_output=True, text=True).stdout
    s = json.loads(out)
    return {"frames": s["frames"], "mpjpe_mm": s["mpjpe"]["mean"], "p_mpjpe_mm": s["p_mpjpe"]["mean"],
            "n_mpjpe_mm": s["n_mpjpe"]["mean"]}


def evaluate(onnx_path, ckpt_path, work, card_path, export_diff):
    import onnxruntime as ort
    import torch
    test = load(work, TEST_SEEDS)
    n = len(test["kp"])
    idx = np.arange(n)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])

    def predict(x):
        return np.concatenate([sess.run(None, {"keypoints": x[b:b + 4096]})[0] for b in range(0, len(x), 4096)])

    gt = targets(test, idx)
    t0 = time.time()
    pred = predict(inputs(test, idx))
    ms_per_window = 1000 * (time.time() - t0) / n
    pred_noisy = predict(inputs(test, idx, noise=0.02, seed=7))
    tmp = os.path.join(work, "eval")
    os.makedirs(tmp, exist_ok=True)
    res = {"all": sitecap_pose(gt, pred, tmp, "all"), "all_noisy": sitecap_pose(gt, pred_noisy, tmp, "all-noisy")}
    seen = test["action"] != HELD_OUT_CLIP
    res["seen_actions"] = sitecap_pose(gt[seen], pred[seen], tmp, "seen")
    per_action = {}
    for a in sorted(set(test["action"])):
        m = test["action"] == a
        per_action[a] = sitecap_pose(gt[m], pred[m], tmp, "action-" + a.replace(":", "-"))
        per_action[a]["mpjpe_noisy_mm"] = sitecap_pose(gt[m], pred_noisy[m], tmp, "noisy-" + a.replace(":", "-"))["mpjpe_mm"]
    # Cross-check sitecap's MPJPE with numpy's.
    mine = 1000 * float(np.linalg.norm(pred - gt, axis=-1).mean())
    assert abs(mine - res["all"]["mpjpe_mm"]) < 1e-2, (mine, res["all"])
    # Baseline: the mean training pose, whatever the input.
    ck = torch.load(ckpt_path, weights_only=False)
    # Error against how far off the optical axis the person is (the normalization drops the
    # person's place in the image, so the camera-frame orientation of the view ray is unknown).
    p0 = test["j3d"][:, 0]
    off = np.degrees(np.arccos(p0[:, 2] / np.linalg.norm(p0, axis=-1)))
    err = 1000 * np.linalg.norm(pred - gt, axis=-1).mean(-1)
    bins = [(0, 10), (10, 20), (20, 30), (30, 90)]
    by_off = {f"{a}-{b} deg": {"frames": int(((off >= a) & (off < b)).sum()),
                               "mpjpe_mm": float(err[(off >= a) & (off < b)].mean()) if ((off >= a) & (off < b)).any() else None}
              for a, b in bins}
    train = load(work, TRAIN_SEEDS)
    mean_pose = targets(train, np.arange(len(train["kp"]))).mean(0)
    base = sitecap_pose(gt, np.broadcast_to(mean_pose, gt.shape), tmp, "mean-pose")
    report = {"validation": res, "per_action": per_action, "by_off_axis_angle": by_off, "mean_pose_baseline": base,
              "ms_per_window_ort_1thread_batch4096": ms_per_window, "export_max_abs_diff_m": export_diff,
              "sequences": int(len(set(test["seq"])))}
    json.dump(report, open(os.path.join(work, "evaluation.json"), "w"), indent=1)
    write_card(onnx_path, card_path, ck, report, train, test)
    print(json.dumps(report, indent=1))
    return report


def toml_str(s):
    return json.dumps(s)


def write_card(onnx_path, card_path, ck, rep, train, test):
    sha = hashlib.sha256(open(onnx_path, "rb").read()).hexdigest()
    v = rep["validation"]
    lines = [f'''name = "pose"
version = "v1"
sha256 = "{sha}"
task = "pose"
description = "sitecap reference 2D-to-3D pose lifter v1: a causal VideoPose3D-style temporal convolutional network (kernel 3, dilations {dilations(WINDOW)}: {WINDOW} frames at 10 frames/s; 256 channels, residual blocks, BatchNorm, {ck['params'] / 1e6:.2f} M parameters); 17 Human3.6M keypoints of the last {WINDOW} frames in, the last frame's 17 joints out, in metres, root-relative, camera axes"
trained_by = "models/train/pose.py"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

[input]
name = "keypoints"
shape = [-1, {WINDOW}, 17, 2]
dtype = "float32"
layout = "h36m-2d-normalized"    # [batch, frame (oldest first), joint, (x, y)]

[output]
name = "joints"
shape = [-1, 17, 3]
dtype = "float32"
layout = "h36m-3d-root-relative-camera"   # metres; pelvis exactly [0, 0, 0]; x right, y down, z forward

[contract]
receptive_field = {WINDOW}
causal = true                    # the output is the LAST frame of the window
fps = {FPS}
normalization = {toml_str(NORMALIZATION)}
joints = {json.dumps(JOINTS)}
flip_pairs = [[1, 4], [2, 5], [3, 6], [11, 14], [12, 15], [13, 16]]

[training]
data = {toml_str("random fixed-camera scenarios (models/train/pose.py generate): a cctv or cobot camera 2-6 m up, aimed at the ground 4-20 m away (+-5 degrees of tilt, 30-85 degrees from straight down), hfov 45-80 degrees, random heading, watching 10-16 workers come and go over 60 s (10-30 s each) doing stand, walk, bend, reach, lift (procedural) or CMU motion capture 131_01 and 131_02 (start-walk-stop; on the spot or walking along random 2-6 point paths at 0.6-1.6 m/s, random headings); rendered at 320x180 (the normalized keypoints do not depend on the resolution); sitecap simulate's ground-truth 2D keypoints and camera-frame 3D joints at 10 frames/s, frames with all 17 keypoints inside the image")}
seeds = {json.dumps(TRAIN_SEEDS)}
sequences = {ck['train_sequences']}    # runs of consecutive in-image frames of one worker
frames = {ck['train_frames']}
epochs = {ck['epochs']}
batch = {ck['batch']}
seed = {ck['seed']}
optimizer = "Adam (amsgrad) lr 1e-3 decayed exponentially to 3e-5, loss MPJPE, dropout 0.25"
augmentation = "Gaussian keypoint noise, sigma uniform in [0, 4%] of the person's 2D height, every frame; horizontal flip (negate x, swap left and right) of half of each batch"
wall_time_s = {ck['wall_s']:.0f}
hardware = "this 2-core machine, CPU"

[validation]
held_out = {toml_str(f"seeds {TEST_SEEDS[0]}-{TEST_SEEDS[-1]} (never trained on), the same generator with the hop clip {HELD_OUT_CLIP} (start-hop-stop, never in training) added; ground-truth 2D keypoints; onnxruntime on the exported model; MPJPE and P-MPJPE by sitecap metrics pose")}
sequences = {rep['sequences']}
frames = {v['all']['frames']}
mpjpe_mm = {v['all']['mpjpe_mm']:.2f}        # seed (its synthetic test set): 50.24
p_mpjpe_mm = {v['all']['p_mpjpe_mm']:.2f}
mpjpe_seen_actions_mm = {v['seen_actions']['mpjpe_mm']:.2f}    # all but the hop clip
p_mpjpe_seen_actions_mm = {v['seen_actions']['p_mpjpe_mm']:.2f}
mpjpe_noisy_2d_mm = {v['all_noisy']['mpjpe_mm']:.2f}     # keypoint noise sigma 2% of the person's height
mean_pose_baseline_mpjpe_mm = {rep['mean_pose_baseline']['mpjpe_mm']:.2f}   # the mean training pose for every frame
onnxruntime_vs_torch_max_abs_m = {rep['export_max_abs_diff_m']:.1e}
''']
    lines.append("[validation.per_action]")
    for a, r in rep["per_action"].items():
        lines.append(f'{toml_str(a)} = {{ frames = {r["frames"]}, mpjpe_mm = {r["mpjpe_mm"]:.2f}, '
                     f'p_mpjpe_mm = {r["p_mpjpe_mm"]:.2f}, mpjpe_noisy_2d_mm = {r["mpjpe_noisy_mm"]:.2f} }}')
    lines.append("")
    lines.append("[validation.off_axis]           # MPJPE by the angle between the optical axis and the pelvis")
    for k, r in rep["by_off_axis_angle"].items():
        if r["mpjpe_mm"] is not None:
            lines.append(f'{toml_str(k)} = {{ frames = {r["frames"]}, mpjpe_mm = {r["mpjpe_mm"]:.2f} }}')
    lines.append("")
    os.makedirs(os.path.dirname(card_path), exist_ok=True)
    open(card_path, "w").write("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["generate", "train", "export", "evaluate", "all"])
    ap.add_argument("--work", default="/tmp/pose")
    ap.add_argument("--out", default=os.path.join(ROOT, "models/pose/v1"))
    ap.add_argument("--epochs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--receptive-field", type=int, default=27,
                    help="frames the lifter sees, a power of 3 (27 for v1; 81 adds a block)")
    a = ap.parse_args()
    global WINDOW
    WINDOW = a.receptive_field
    blocks_for(WINDOW)
    ckpt = os.path.join(a.work, "run", "last.pt")
    onnx_path = os.path.join(a.out, "model.onnx")
    if a.what in ("generate", "all"):
        generate(a.work)
    if a.what in ("train", "all"):
        train(a.work, ckpt, a.epochs, a.seed)
    if a.what in ("export", "all"):
        export(ckpt, onnx_path, a.work)
    if a.what in ("evaluate", "all"):
        diff = json.load(open(os.path.join(a.work, "export.json")))["max_abs_diff_m"]
        evaluate(onnx_path, ckpt, a.work, os.path.join(a.out, "card.toml"), diff)


if __name__ == "__main__":
    main()
