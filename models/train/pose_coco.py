#!/usr/bin/env python3
"""COCO-17-input 2D->3D pose lifter (`pose@v2`): pose.py's causal VideoPose3D-style network
with COCO-17 keypoints in (the order YOLO-pose and most 2D detectors write) and the same
17 Human3.6M joints out, metres, root-relative (pelvis = 0), camera axes. Trained with
detector-like keypoint noise and dropout so that it runs on a keypoint model's output.

Runs by hand, never in CI, on pose.py's data (`pose.py generate --work W` first; same
scenarios, train seeds 1-80, held-out seeds 101-112):

  python models/train/pose_coco.py all --work /tmp/pose --out models/pose/v2

COCO keypoints from the simulator's skeleton: the 12 limb keypoints are the Human3.6M
joints of the same name (shoulders, elbows, wrists, hips, knees, ankles), projected as the
simulator projects them; the 5 face points are placed in 3D on the head (centre 60% of the
way from neck to head top; nose 10 cm forward; eyes 3 cm up, 8 cm forward, 3.5 cm to the
side; ears 7.5 cm to the side) in the head's frame (up: neck to head top; side: right to
left shoulder; forward: their cross product) and projected with the camera's pinhole
intrinsics, fitted per scenario from the simulator's own 2D/3D pairs (exact: residual
printed).

Input normalization (the contract; replay computes exactly this), per window: the LAST
frame's root is the midpoint of its two hips (COCO 11, 12; both must be visible); every
visible keypoint of every frame minus that root, divided by h = max(y) - min(y) over the
last frame's visible keypoints (pixels; at least 1). A keypoint that is not visible
(confidence below the stage's threshold) is (0, 0) after normalization, i.e. at the root.
Frames before a track's first frame repeat its first frame.

Detector-like corruption in training (how a real 2D detector errs, modelled simply):
  * jitter: Gaussian noise per keypoint and frame, sigma uniform in [0, 5%] of the person's
    2D height per window, 1.5x on wrists and ankles (the extremities detectors miss most);
  * dropout: each keypoint of each frame is missing (set to the root) with a probability
    drawn per window uniformly in [0, 20%], and the face points and wrists twice as often;
  * outliers: 2% of keypoints jump by Gaussian noise of 20% of the height (a wrong limb).
The held-out evaluation reports MPJPE from the true COCO keypoints and from keypoints with
this corruption at fixed middle settings (sigma 2.5%, dropout 10%, outliers 2%).
"""
import argparse
import hashlib
import json
import os
import sys
import time

import numpy as np

import pose as P

COCO = ["nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
        "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip",
        "left_knee", "right_knee", "left_ankle", "right_ankle"]
# COCO limb keypoint -> Human3.6M joint of the same name.
LIMBS = {5: 11, 6: 14, 7: 12, 8: 15, 9: 13, 10: 16, 11: 4, 12: 1, 13: 5, 14: 2, 15: 6, 16: 3}
FLIP = [0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15]
NOISIER = [9, 10, 15, 16]
DROPPIER = [0, 1, 2, 3, 4, 9, 10]
NORMALIZATION = ("per window: root = midpoint of the last frame's two hips (COCO 11, 12; both visible); every visible "
                 "keypoint of every frame minus the root, divided by h = max(y) - min(y) over the last frame's visible "
                 "keypoints in pixels (h at least 1); a keypoint that is not visible is (0, 0); oldest frame first; "
                 "frames before a track's first frame repeat its first frame")
EVAL_CORRUPTION = (0.025, 0.10, 0.02)


def face_3d(j3):
    """The five COCO face points [..., 5, 3] from Human3.6M joints [..., 17, 3] (camera frame)."""
    neck, top = j3[..., 9, :], j3[..., 10, :]
    up = top - neck
    up = up / np.maximum(np.linalg.norm(up, axis=-1, keepdims=True), 1e-9)
    side = j3[..., 11, :] - j3[..., 14, :]                     # right to left shoulder
    side = side - (side * up).sum(-1, keepdims=True) * up
    side = side / np.maximum(np.linalg.norm(side, axis=-1, keepdims=True), 1e-9)
    fwd = np.cross(side, up)                                     # body x = y (left) x z (up)
    c = neck + 0.6 * (top - neck)
    pts = [c + 0.10 * fwd,
           c + 0.03 * up + 0.08 * fwd + 0.035 * side, c + 0.03 * up + 0.08 * fwd - 0.035 * side,
           c + 0.075 * side, c - 0.075 * side]
    return np.stack(pts, axis=-2)


def fit_intrinsics(kp, j3):
    """(fx, fy, cx, cy) by least squares from 2D/3D pairs, and the worst residual (px)."""
    X, Y, Z = j3[..., 0].ravel(), j3[..., 1].ravel(), j3[..., 2].ravel()
    u, v = kp[..., 0].ravel(), kp[..., 1].ravel()
    fx, cx = np.polyfit(X / Z, u, 1)
    fy, cy = np.polyfit(Y / Z, v, 1)
    res = max(np.abs(fx * X / Z + cx - u).max(), np.abs(fy * Y / Z + cy - v).max())
    return (fx, fy, cx, cy), float(res)


def to_coco(data):
    """Replaces data["kp"] (Human3.6M pixels) by COCO-17 pixels, per scenario."""
    seeds = np.array([s.split(":")[0] for s in data["seq"]])
    out = np.zeros_like(data["kp"])
    worst = 0.0
    for s in sorted(set(seeds)):
        m = seeds == s
        kp, j3 = data["kp"][m].astype(np.float64), data["j3d"][m].astype(np.float64)
        (fx, fy, cx, cy), res = fit_intrinsics(kp, j3)
        worst = max(worst, res)
        f3 = face_3d(j3)
        face = np.stack([fx * f3[..., 0] / f3[..., 2] + cx, fy * f3[..., 1] / f3[..., 2] + cy], -1)
        c = np.zeros_like(kp)
        c[:, :5] = face
        for ci, hi in LIMBS.items():
            c[:, ci] = kp[:, hi]
        out[m] = c
    data["kp"] = out.astype(np.float32)
    data["visible"] = np.ones(out.shape[:2], bool)
    return worst


def load(work, seeds):
    data = P.load(work, seeds)
    worst = to_coco(data)
    print(f"COCO keypoints of seeds {seeds[0]}-{seeds[-1]}: pinhole fit residual at most {worst:.4f} px", file=sys.stderr)
    return data


def normalize(win, vis):
    """win [..., W, 17, 2] px, vis [..., W, 17] -> the contract's normalized input."""
    last, lvis = win[..., -1, :, :], vis[..., -1, :]
    root = 0.5 * (last[..., 11, :] + last[..., 12, :])
    ys = np.where(lvis, last[..., 1], np.nan)
    h = np.maximum(np.nanmax(ys, -1) - np.nanmin(ys, -1), 1.0)
    x = (win - root[..., None, None, :]) / h[..., None, None, None]
    return np.where(vis[..., None], x, 0.0).astype(np.float32)


def heights(kp):
    return np.maximum(kp[..., 1].max(-1) - kp[..., 1].min(-1), 1.0)


def corrupt(win, h, rng, sigma, drop, outlier):
    """Detector-like jitter, dropout and outliers (module docstring); sigma and drop per
    window [B]; hips of the last frame stay visible (replay needs them for the root)."""
    b = win.shape[0]
    scale = np.ones(17, np.float32)
    scale[NOISIER] = 1.5
    noise = rng.standard_normal(win.shape).astype(np.float32) * scale[None, None, :, None]
    win = win + noise * (sigma * h)[:, None, None, None]
    jump = rng.random(win.shape[:3]) < outlier
    win = win + np.where(jump[..., None], rng.standard_normal(win.shape).astype(np.float32) * (0.2 * h)[:, None, None, None], 0)
    rate = np.ones(17, np.float32)
    rate[DROPPIER] = 2.0
    vis = rng.random(win.shape[:3]) >= drop[:, None, None] * rate[None, None, :]
    vis[:, -1, 11:13] = True
    assert vis.shape[0] == b
    return win, vis


def inputs(data, idx, corruption=None, seed=0):
    win = data["kp"][data["win"][idx]]
    vis = np.ones(win.shape[:3], bool)
    if corruption:
        rng = np.random.default_rng(seed)
        s, d, o = corruption
        n = len(idx)
        win, vis = corrupt(win, heights(data["kp"][idx]), rng, np.full(n, s, np.float32), np.full(n, d, np.float32), o)
    return normalize(win, vis)


def train(work, out_ckpt, epochs, seed, batch=1024, threads=2):
    import torch
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(seed)
    data, test = load(work, P.TRAIN_SEEDS), load(work, P.TEST_SEEDS)
    n = len(data["kp"])
    print(f"training frames {n}, held-out frames {len(test['kp'])}", file=sys.stderr)
    net = P.build_net()
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), lr=1e-3, amsgrad=True)
    decay = 0.03 ** (1.0 / max(epochs - 1, 1))
    flip = torch.tensor(FLIP)
    hflip = torch.tensor(P.FLIP)
    kp_all, j3_all, win_all = data["kp"], data["j3d"], data["win"]
    h_all = heights(kp_all)
    tidx = np.linspace(0, len(test["kp"]) - 1, 4000).astype(np.int64)
    tx = torch.tensor(inputs(test, tidx, EVAL_CORRUPTION, 7))
    ty = torch.tensor(P.targets(test, tidx))
    log, started = [], time.time()
    for epoch in range(epochs):
        net.train()
        for g in opt.param_groups:
            g["lr"] = 1e-3 * decay ** epoch
        perm = rng.permutation(n)
        total, count = 0.0, 0
        for b0 in range(0, n - batch + 1, batch):
            idx = perm[b0:b0 + batch]
            m = len(idx)
            win, vis = corrupt(kp_all[win_all[idx]], h_all[idx], rng,
                               rng.uniform(0.0, 0.05, m).astype(np.float32),
                               rng.uniform(0.0, 0.20, m).astype(np.float32), 0.02)
            x = torch.from_numpy(normalize(win, vis))
            j = j3_all[idx]
            y = torch.from_numpy((j - j[:, 0:1]).astype(np.float32))
            fl = torch.from_numpy(rng.random(m) < 0.5)
            x = torch.where(fl[:, None, None, None], x[:, :, flip] * torch.tensor([-1.0, 1.0]), x)
            y = torch.where(fl[:, None, None], y[:, hflip] * torch.tensor([-1.0, 1.0, 1.0]), y)
            loss = (net(x) - y).norm(dim=-1).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * m
            count += m
        net.eval()
        with torch.no_grad():
            val = (net(tx) - ty).norm(dim=-1).mean().item()
        log.append({"epoch": epoch + 1, "train_mpjpe_mm": 1000 * total / count,
                    "heldout_sample_noisy_mpjpe_mm": 1000 * val, "wall_s": time.time() - started})
        print(json.dumps(log[-1]), file=sys.stderr)
        os.makedirs(os.path.dirname(out_ckpt), exist_ok=True)
        torch.save({"state": net.state_dict(), "window": P.WINDOW, "epochs": epoch + 1, "seed": seed, "batch": batch,
                    "wall_s": time.time() - started, "params": params, "train_frames": n, "log": log,
                    "train_sequences": int(len(set(data["seq"])))}, out_ckpt)
    return out_ckpt


def export(ckpt_path, onnx_path, work):
    import torch
    import onnxruntime as ort
    ck = torch.load(ckpt_path, weights_only=False)
    net = P.build_net()
    net.load_state_dict(ck["state"])
    net.eval()
    os.makedirs(os.path.dirname(onnx_path), exist_ok=True)
    torch.onnx.export(net, torch.zeros(1, P.WINDOW, 17, 2), onnx_path, input_names=["keypoints"],
                      output_names=["joints"], dynamic_axes={"keypoints": {0: "batch"}, "joints": {0: "batch"}},
                      opset_version=17, dynamo=False)
    test = load(work, P.TEST_SEEDS)
    x = inputs(test, np.linspace(0, len(test["kp"]) - 1, 256).astype(np.int64))
    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = net(torch.tensor(x)).numpy()
    diff = float(np.abs(sess.run(None, {"keypoints": x})[0] - ref).max())
    assert diff < 1e-4, diff
    return diff


def evaluate(onnx_path, ckpt_path, work, card_path, diff, sitecap):
    import onnxruntime as ort
    import torch
    P.SITECAP = sitecap
    test = load(work, P.TEST_SEEDS)
    idx = np.arange(len(test["kp"]))
    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])

    def predict(x):
        return np.concatenate([sess.run(None, {"keypoints": x[b:b + 4096]})[0] for b in range(0, len(x), 4096)])

    gt = P.targets(test, idx)
    tmp = os.path.join(work, "eval-coco")
    os.makedirs(tmp, exist_ok=True)
    res = {"true": P.sitecap_pose(gt, predict(inputs(test, idx)), tmp, "coco-true"),
           "noisy": P.sitecap_pose(gt, predict(inputs(test, idx, EVAL_CORRUPTION, 7)), tmp, "coco-noisy")}
    ck = torch.load(ckpt_path, weights_only=False)
    write_card(onnx_path, card_path, ck, res, diff, len(set(test["seq"])))
    print(json.dumps(res, indent=1))


def write_card(onnx_path, card_path, ck, res, diff, sequences):
    sha = hashlib.sha256(open(onnx_path, "rb").read()).hexdigest()
    s, d, o = EVAL_CORRUPTION
    t, nz = res["true"], res["noisy"]
    text = f'''name = "pose"
version = "v2"
sha256 = "{sha}"
task = "pose"
description = "sitecap reference 2D-to-3D pose lifter v2 with COCO-17 input (YOLO-pose and most 2D keypoint models): pose@v1's causal temporal convolutional network ({P.WINDOW} frames at 10 frames/s, {ck['params'] / 1e6:.2f} M parameters), 17 COCO keypoints of the last {P.WINDOW} frames in, the last frame's 17 Human3.6M joints out, metres, root-relative, camera axes; trained with detector-like keypoint noise, dropout and outliers. The one new lifter version: a UAV-view lifter, if one is trained, is a later version"
trained_by = "models/train/pose_coco.py"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

[input]
name = "keypoints"
shape = [-1, {P.WINDOW}, 17, 2]
dtype = "float32"
layout = "coco17-2d-normalized"    # [batch, frame (oldest first), keypoint (COCO order), (x, y)]
keypoints = "coco17"

[output]
name = "joints"
shape = [-1, 17, 3]
dtype = "float32"
layout = "h36m-3d-root-relative-camera"   # metres; pelvis exactly [0, 0, 0]; x right, y down, z forward

[contract]
receptive_field = {P.WINDOW}
causal = true
fps = {P.FPS}
normalization = {json.dumps(NORMALIZATION)}
keypoints = {json.dumps(COCO)}
joints = {json.dumps(P.JOINTS)}

[training]
data = "pose@v1's scenarios (models/train/pose.py generate, seeds 1-80); COCO-17 keypoints from the simulator's skeleton (limbs: the Human3.6M joints of the same name; face: points on the head projected with the camera's fitted intrinsics; see models/train/pose_coco.py)"
sequences = {ck['train_sequences']}
frames = {ck['train_frames']}
epochs = {ck['epochs']}
batch = {ck['batch']}
seed = {ck['seed']}
optimizer = "Adam (amsgrad) lr 1e-3 decayed exponentially, loss MPJPE, dropout 0.25"
augmentation = "detector-like corruption per window: Gaussian jitter sigma uniform in [0, 5%] of the 2D height (1.5x on wrists and ankles), keypoint dropout uniform in [0, 20%] (2x on face points and wrists; a dropped keypoint is at the root), 2% outliers of 20% of the height; horizontal flip of half of each batch"
wall_time_s = {ck['wall_s']:.0f}
hardware = "this 2-core machine, CPU, 2 threads"

[validation]
held_out = "seeds 101-112 (never trained on) with the hop clip mocap:131_03 (never in training); onnxruntime on the exported model; MPJPE and P-MPJPE by sitecap metrics pose"
sequences = {sequences}
frames = {t['frames']}
mpjpe_true_coco_mm = {t['mpjpe_mm']:.2f}
p_mpjpe_true_coco_mm = {t['p_mpjpe_mm']:.2f}
mpjpe_noisy_coco_mm = {nz['mpjpe_mm']:.2f}     # jitter sigma {s:.1%} of the height, dropout {d:.0%}, outliers {o:.0%}
p_mpjpe_noisy_coco_mm = {nz['p_mpjpe_mm']:.2f}
onnxruntime_vs_torch_max_abs_m = {diff:.1e}
'''
    os.makedirs(os.path.dirname(card_path), exist_ok=True)
    open(card_path, "w").write(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["train", "export", "evaluate", "all"])
    ap.add_argument("--work", default="/tmp/pose")
    ap.add_argument("--out", default=os.path.join(P.ROOT, "models/pose/v2"))
    ap.add_argument("--epochs", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--sitecap", default=P.SITECAP)
    a = ap.parse_args()
    ckpt = os.path.join(a.work, "run-coco", "last.pt")
    onnx_path = os.path.join(a.out, "model.onnx")
    if a.what in ("train", "all"):
        train(a.work, ckpt, a.epochs, a.seed, threads=a.threads)
    diff = None
    if a.what in ("export", "all", "evaluate"):
        diff = export(ckpt, onnx_path, a.work)
    if a.what in ("evaluate", "all"):
        evaluate(onnx_path, ckpt, a.work, os.path.join(a.out, "card.toml"), diff, a.sitecap)


if __name__ == "__main__":
    main()
