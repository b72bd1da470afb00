#!/usr/bin/env python3
"""Reference 2D keypoint model (`keypoints@v1`): one person class and 17 COCO keypoints per
anchor, exported in the YOLOv8-pose layout, so the shipped pipeline runs phase 3 (the COCO-input
lifter pose@v2 and the force check) on footage with no annotation layer.

Plain PyTorch, reusing detector.py's backbone and neck (build_model), its task-aligned
assignment (assign), box losses and EMA by import; the heads are this file's: per level a
box branch (4), a person-score branch (1) and a keypoint branch (17 x (x, y, visibility)).

Runs by hand, never in CI:

  data      writes random fixed-camera scenarios (pose.py's generator: cctv/cobot cameras
            2-6 m up, 10-16 workers walking, bending, reaching, lifting, motion capture) at
            1280x720 with random blur/noise, and the shipped `cobot` scenario, simulates them
            with `sitecap simulate --export-yolo`, and caches the letterboxed frames with each
            worker's box (from /gt/<cam>/objects) and COCO-17 keypoints (from /gt/<cam>/poses,
            mapped by pose_coco.py's functions: limbs = the Human3.6M joints of the same name,
            face points on the head projected with the fitted intrinsics);
  train     trains (1 thread, checkpoint/resume from OUT/last.pt);
  export    ONNX (opset 17) in the YOLOv8-pose layout with Ultralytics-style metadata, checked
            with onnxruntime against PyTorch;
  evaluate  the exported model through onnxruntime on the held-out caches (seeds never trained
            on): person recall, PCK@0.1 of the torso and mean pixel error of the 12 limb
            keypoints, ms/frame at 1 thread; writes the card.

  python models/train/keypoints.py data --work /tmp/kp1
  python models/train/keypoints.py train --work /tmp/kp1 --minutes 40
  python models/train/keypoints.py export --work /tmp/kp1 --out models/keypoints/v1
  python models/train/keypoints.py evaluate --work /tmp/kp1 --out models/keypoints/v1

Contract of the exported model (replay/src/keypoints.rs implements exactly this):
  input  `images` float32 [1, 3, 192, 320], RGB, [0, 1]; sitecap's letterbox (replay's
         detect::letterbox: OpenCV INTER_LINEAR resize keeping the aspect ratio, padding 114
         split evenly): a 1280x720 frame becomes 320x180 with 6 rows above and 6 below.
  output `output0` float32 [1, 56, 1260]: per anchor box cx, cy, w, h (input pixels), the
         person score (sigmoid), then 17 x (x, y, visibility sigmoid) in COCO order; no NMS.
         Anchors: strides 8, 16, 32 (40x24, 20x12, 10x6), row-major, in that order.
  A keypoint's visibility target is "inside the frame" (the simulator has no occlusion flag).
"""
from __future__ import annotations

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

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import pose as P            # noqa: E402  the random fixed-camera scenario generator, read_poses
import pose_coco as PC      # noqa: E402  COCO-17 from the simulator's skeleton

ROOT = P.ROOT
SITECAP = os.environ.get("SITECAP", "/var/cache/sitecap-ci/target/release/sitecap")
SRC_W, SRC_H = 1280, 720
IN_W, IN_H = 320, 192
SCALE = min(IN_W / SRC_W, IN_H / SRC_H)           # 0.25
PAD_Y = (IN_H - round(SRC_H * SCALE)) // 2        # 6
PAD_X = (IN_W - round(SRC_W * SCALE)) // 2        # 0
STRIDES = (8, 16, 32)
K = 17
LIMB_KPS = list(range(5, 17))                     # COCO 5-16: shoulders .. ankles
TRAIN_SCENES = list(range(1, 25))                 # pose.py generator, training seeds
TRAIN_COBOT = [1, 2, 3]
TEST_SCENES = [101, 102]                          # held out (pose.py's held-out actions too)
TEST_COBOT = [101]
SCENE_STEP = 3                                    # every 3rd frame of a 60 s, 10 fps scene
PRESET = dict(widths=(16, 32, 48, 96, 128), neck=(48, 64), head=(32, 48, 64), depth=(1, 1, 1),
              batch=16, lr=3e-3, seed=1)


# ----------------------------------------------------------------------------- data

def scene_text(seed, held_out):
    """pose.py's random fixed-camera scenario at 1280x720 (its visibility checks depend on
    the field of view only), with seeded blur, noise and slow illumination change."""
    P.WIDTH, P.HEIGHT = SRC_W, SRC_H
    text = P.scenario(seed, held_out)
    rng = random.Random(7919 * seed + 3)
    fx = (f"blur_sigma = {rng.uniform(0.0, 1.0):.2f}\nnoise_sigma = {rng.uniform(0.0, 3.0):.2f}\n"
          f"illumination = {rng.uniform(0.0, 0.1):.3f}\n")
    old = "blur_sigma = 0.0\nnoise_sigma = 0.0\nillumination = 0.0\n"
    assert old in text
    return text.replace(old, fx).replace("jpeg_quality = 50", "jpeg_quality = 90")


def read_layer(gt_path):
    """Per frame index: {track id: box xywh} of the workers, {track id: (kp2d, j3d)}."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    boxes, poses = {}, {}
    with open(gt_path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, ch, _, d in r.iter_decoded_messages():
            if ch.topic.endswith("/objects"):
                fb = boxes.setdefault(d.frame.frame_index, {})
                for o in d.objects:
                    if o.class_name == "worker":
                        fb[o.track_id] = (o.box.x, o.box.y, o.box.width, o.box.height)
            elif ch.topic.endswith("/poses"):
                fp = poses.setdefault(d.frame.frame_index, {})
                for p in d.poses:
                    if len(p.keypoints_2d) == 17 and len(p.joints_3d) == 17:
                        fp[p.track_id] = (np.array([(k.x, k.y) for k in p.keypoints_2d]),
                                          np.array([(j.x, j.y, j.z) for j in p.joints_3d]))
    return boxes, poses


def coco_keypoints(poses):
    """{frame: {tid: (kp, j3)}} -> {frame: {tid: [17, 2] COCO pixels}}; the face points need
    the camera's intrinsics, fitted from all of the scenario's 2D/3D pairs."""
    kp = np.array([v[0] for f in poses.values() for v in f.values()])
    j3 = np.array([v[1] for f in poses.values() for v in f.values()])
    ok = j3[..., 2].min(1) > 0.1
    (fx, fy, cx, cy), res = PC.fit_intrinsics(kp[ok], j3[ok])
    out = {}
    for fr, f in poses.items():
        for tid, (k2, k3) in f.items():
            c = np.zeros((17, 2))
            f3 = PC.face_3d(k3)
            z = np.maximum(f3[:, 2], 1e-6)
            c[:5] = np.stack([fx * f3[:, 0] / z + cx, fy * f3[:, 1] / z + cy], -1)
            for ci, hi in PC.LIMBS.items():
                c[ci] = k2[hi]
            if (k3[:, 2] > 0.1).all() and np.isfinite(c).all():
                out.setdefault(fr, {})[tid] = c
    return out, res


def letterbox(img_rgb):
    """replay's detect::letterbox for a 1280x720 frame: INTER_LINEAR to 320x180, pad 114."""
    import cv2
    small = cv2.resize(img_rgb, (round(SRC_W * SCALE), round(SRC_H * SCALE)), interpolation=cv2.INTER_LINEAR)
    out = np.full((IN_H, IN_W, 3), 114, np.uint8)
    out[PAD_Y:PAD_Y + small.shape[0], PAD_X:PAD_X + small.shape[1]] = small
    return out


def simulate(work, name, scenario, seed):
    raw, yolo = os.path.join(work, "raw", name), os.path.join(work, "yolo", name)
    subprocess.run(["rm", "-rf", raw, yolo], check=True)     # a killed run's leftovers
    res = json.loads(subprocess.run([SITECAP, "simulate", "--scenario", scenario, "--seed", str(seed), "--out", raw,
                                     "--export-yolo", yolo, "--json", "--skip-existing"],
                                    check=True, capture_output=True, text=True).stdout.splitlines()[0])
    return res, yolo


def cache_session(work, name, scenario, seed, step):
    """Simulates one session and caches every `step`-th frame: OUT.npy images [N, 192, 320, 3]
    uint8, OUT.json people per frame (box xyxy and keypoints x, y, vis in input pixels)."""
    from PIL import Image
    out = os.path.join(work, "cache", name)
    os.makedirs(os.path.dirname(out), exist_ok=True)
    if os.path.exists(out + ".json"):
        return out
    res, yolo = simulate(work, name, scenario, seed)
    boxes, poses = read_layer(res["annotations"])
    kps, fit = coco_keypoints(poses)
    imgs = {int(os.path.basename(p)[:-4].rsplit("-", 1)[1]): p
            for p in glob.glob(os.path.join(yolo, "images", "*", "*.jpg"))}
    frames = sorted(f for f in imgs if f % step == 0)
    mm = np.lib.format.open_memmap(out + ".tmp.npy", mode="w+", dtype=np.uint8, shape=(len(frames), IN_H, IN_W, 3))
    people = []
    for i, fr in enumerate(frames):
        with Image.open(imgs[fr]) as im:
            mm[i] = letterbox(np.asarray(im.convert("RGB")))
        ps = []
        for tid, (x, y, w, h) in sorted(boxes.get(fr, {}).items()):
            if w < 2 or h < 2:
                continue
            box = [x * SCALE + PAD_X, y * SCALE + PAD_Y, (x + w) * SCALE + PAD_X, (y + h) * SCALE + PAD_Y]
            c = kps.get(fr, {}).get(tid)
            kp = None
            if c is not None:
                vis = (c[:, 0] >= 0) & (c[:, 0] < SRC_W) & (c[:, 1] >= 0) & (c[:, 1] < SRC_H)
                kp = [[float(a * SCALE + PAD_X), float(b * SCALE + PAD_Y), float(v)] for (a, b), v in zip(c, vis)]
            ps.append({"track": tid, "box": box, "kp": kp})
        people.append(ps)
    mm.flush()
    del mm
    os.replace(out + ".tmp.npy", out + ".npy")
    with open(out + ".json", "w") as f:
        json.dump({"name": name, "seed": seed, "frames": frames, "people": people, "fit_residual_px": fit}, f)
    # the rendered session and the JPEGs are not needed again
    for p in glob.glob(os.path.join(work, "raw", name, "*.mcap")):
        if not p.endswith(".gt.mcap"):
            os.remove(p)
    subprocess.run(["rm", "-rf", yolo], check=True)
    n = sum(len(p) for p in people)
    print(f"cached {name}: {len(frames)} frames, {n} workers, intrinsics fit residual {fit:.4f} px", flush=True)
    return out


def sessions(held_out):
    scenes, cobots = (TEST_SCENES, TEST_COBOT) if held_out else (TRAIN_SCENES, TRAIN_COBOT)
    return [(f"cobot-{s}", "cobot", s, 1) for s in cobots] + [(f"scene-{s}", None, s, SCENE_STEP) for s in scenes]


def make_data(work):
    os.makedirs(os.path.join(work, "scenarios"), exist_ok=True)
    t0 = time.time()
    for held_out in (True, False):
        for name, scen, seed, step in sessions(held_out):
            if scen is None:
                scen = os.path.join(work, "scenarios", name + ".toml")
                open(scen, "w").write(scene_text(seed, held_out))
            cache_session(work, name, scen, seed, step)
            print(f"  {time.time() - t0:.0f}s", flush=True)


def cache_paths(work, held_out):
    return [os.path.join(work, "cache", n) for n, _, _, _ in sessions(held_out)]


class Data:
    """Caches seen as one data set: images and per frame the people."""
    def __init__(self, prefixes):
        self.parts, self.index, self.people, self.names = [], [], [], []
        for k, pre in enumerate(prefixes):
            self.parts.append(np.load(pre + ".npy", mmap_mode="r"))
            meta = json.load(open(pre + ".json"))
            self.people += meta["people"]
            self.names += [(meta["name"], f) for f in meta["frames"]]
            self.index += [(k, i) for i in range(len(meta["frames"]))]

    def image(self, i):
        k, j = self.index[i]
        return self.parts[k][j]

    def __len__(self):
        return len(self.index)



# ----------------------------------------------------------------------------- network

def build_net(preset=PRESET):
    """detector.py's backbone and PAN neck (its heads dropped) with this file's heads."""
    import torch
    import torch.nn as nn
    import torch.nn.functional as F
    import detector as D

    body = D.build_model(preset["widths"], preset["neck"], preset["head"], preset["depth"])
    body.heads = None
    ConvBN = type(body.lat5)               # detector.py's Conv + BatchNorm + ReLU
    n3, n = preset["neck"]

    class Head(nn.Module):
        """One level: box (4), person score (1), keypoints (17 x (dx, dy, visibility))."""
        def __init__(self, c, m):
            super().__init__()
            mk = max(m, 64)
            self.box = nn.Sequential(ConvBN(c, m, 3), nn.Conv2d(m, 4, 1))
            self.cls = nn.Sequential(ConvBN(c, m, 3), nn.Conv2d(m, 1, 1))
            self.kpt = nn.Sequential(ConvBN(c, mk, 3), ConvBN(mk, mk, 3), nn.Conv2d(mk, 3 * K, 1))
            nn.init.constant_(self.cls[-1].bias, -math.log((1 - 0.01) / 0.01))
            for conv in (self.box[-1], self.kpt[-1]):
                nn.init.zeros_(conv.bias)
                nn.init.normal_(conv.weight, std=0.01)

        def forward(self, x):
            b = x.shape[0]
            return self.box(x).reshape(b, 4, -1), self.cls(x).reshape(b, 1, -1), self.kpt(x).reshape(b, 3 * K, -1)

    class KeypointNet(nn.Module):
        def __init__(self):
            super().__init__()
            self.body = body
            self.heads = nn.ModuleList([Head(n3, preset["head"][0]), Head(n, preset["head"][1]), Head(n, preset["head"][2])])
            self.export_mode = False

        def neck(self, x):
            """detector.py's Detector.raw up to its heads (the same modules, the same order)."""
            m = self.body
            f8 = m.s8(m.stem(x))
            f16 = m.s16(f8)
            f32 = m.s32(f16)
            p5 = m.lat5(f32)
            p4 = m.lat4(f16) + F.interpolate(p5, scale_factor=2.0, mode="nearest")
            n3_ = m.lat3(f8) + F.interpolate(m.red4(p4), scale_factor=2.0, mode="nearest")
            n4 = m.out4b(m.out4(p4) + m.down3(n3_))
            n5 = m.out5b(p5 + m.down4(n4))
            return n3_, n4, n5

        def forward(self, x):
            """-> boxes cxcywh [B,4,N], person logits [B,1,N], keypoints [B,K,3,N] (x, y in input
            pixels, visibility logit); export mode: the YOLOv8-pose output [B, 5 + 3K, N]."""
            h, w = x.shape[2], x.shape[3]
            outs = [hd(f) for hd, f in zip(self.heads, self.neck(x))]
            box = torch.cat([o[0] for o in outs], 2)
            cls = torch.cat([o[1] for o in outs], 2)
            kr = torch.cat([o[2] for o in outs], 2)
            boxes, logits = self.body.decode(torch.cat([box, cls], 1), h, w)
            pts, st = self.body.anchors(h, w, x.device)
            b, nn_ = x.shape[0], kr.shape[2]
            kr = kr.reshape(b, K, 3, nn_)
            xy = pts.t().reshape(1, 1, 2, nn_) + kr[:, :, :2] * 2.0 * st.t().reshape(1, 1, 1, nn_)
            kp = torch.cat([xy, kr[:, :, 2:]], 2)
            if self.export_mode:
                kp = torch.cat([xy, torch.sigmoid(kr[:, :, 2:])], 2)
                return torch.cat([boxes, torch.sigmoid(logits), kp.reshape(b, 3 * K, nn_)], 1)
            return boxes, logits, kp

    return KeypointNet()


def anchor_count():
    return sum((IN_H // s) * (IN_W // s) for s in STRIDES)


# ----------------------------------------------------------------------------- training

def make_batch(ds, idx, rng):
    """-> images [B,3,H,W], gt [B,G,5] (class 0, xyxy), mask [B,G], kps [B,G,17,3], has_kp [B,G]."""
    import torch
    imgs = np.stack([ds.image(i) for i in idx]).astype(np.float32) / 255.0
    g = max(1, max(len(ds.people[i]) for i in idx))
    gt = np.zeros((len(idx), g, 5), np.float32)
    kps = np.zeros((len(idx), g, K, 3), np.float32)
    mask = np.zeros((len(idx), g), bool)
    has = np.zeros((len(idx), g), bool)
    for b, i in enumerate(idx):
        for j, p in enumerate(ds.people[i]):
            gt[b, j, 1:] = p["box"]
            mask[b, j] = True
            if p["kp"] is not None:
                kps[b, j] = p["kp"]
                has[b, j] = True
        if rng is not None:
            if rng.random() < 0.5:                      # horizontal flip, left and right swapped
                imgs[b] = imgs[b, :, ::-1]
                x1 = IN_W - gt[b, :, 3]
                gt[b, :, 3] = IN_W - gt[b, :, 1]
                gt[b, :, 1] = x1
                kps[b] = kps[b][:, PC.FLIP]
                kps[b, :, :, 0] = IN_W - kps[b, :, :, 0]
            a, sh = rng.uniform(0.7, 1.3), rng.uniform(-0.1, 0.1)
            area = imgs[b, PAD_Y:IN_H - PAD_Y]          # the pad value stays exact
            np.clip(area * a + sh, 0.0, 1.0, out=area)
    x = torch.from_numpy(np.ascontiguousarray(imgs.transpose(0, 3, 1, 2)))
    return x, torch.from_numpy(gt), torch.from_numpy(mask), torch.from_numpy(kps), torch.from_numpy(has)


def compute_loss(net, boxes, logits, kp, gt, mask, kps, has, w_box=7.5, w_cls=0.5, w_kpt=10.0, w_vis=1.0):
    """detector.py's task-aligned assignment (one class) and its box/score losses; on the
    positives, L1 of the keypoints in units of the person's box height (visible ones) and BCE
    of their visibility."""
    import torch
    import torch.nn.functional as F
    import detector as D
    pts, st = net.body.anchors(IN_H, IN_W, boxes.device)
    pbox = D.cxcywh_to_xyxy(boxes.permute(0, 2, 1))
    plog = logits.permute(0, 2, 1)                                   # B,N,1
    fg, tbox, tscore = D.assign(pbox.detach(), plog.detach().sigmoid(), pts, st, gt, mask)
    tscore = tscore[..., :1]
    tsum = tscore.sum().clamp(min=1.0)
    l_cls = F.binary_cross_entropy_with_logits(plog, tscore, reduction="sum") / tsum
    zero = pbox.sum() * 0.0
    if not fg.any():
        return w_cls * l_cls + zero, [zero.detach(), l_cls.detach(), zero.detach(), zero.detach()]
    wgt = tscore.sum(-1)[fg]
    giou = D.box_iou_pairwise(pbox[fg], tbox[fg], giou=True)
    l_box = ((1.0 - giou) * wgt).sum() / tsum
    # the person each positive was given: the ground-truth box it regresses to
    same = (tbox.unsqueeze(2) == gt[..., 1:5].unsqueeze(1)).all(-1) & mask.unsqueeze(1)   # B,N,G
    gidx = same.float().argmax(-1)                                                          # B,N
    b_i, n_i = fg.nonzero(as_tuple=True)
    g_i = gidx[b_i, n_i]
    ok = has[b_i, g_i]
    if not ok.any():
        return w_box * l_box + w_cls * l_cls + kp.sum() * 0.0, [l_box.detach(), l_cls.detach(), zero.detach(), zero.detach()]
    b_i, n_i, g_i = b_i[ok], n_i[ok], g_i[ok]
    t = kps[b_i, g_i]                                                 # M,K,3
    p = kp[b_i, :, :, n_i]                                            # M,K,3
    hgt = (gt[b_i, g_i, 4] - gt[b_i, g_i, 2]).clamp(min=4.0)
    v = t[..., 2]
    l_kpt = ((p[..., :2] - t[..., :2]).abs().sum(-1) / hgt[:, None] * v).sum() / v.sum().clamp(min=1.0)
    l_vis = F.binary_cross_entropy_with_logits(p[..., 2], v)
    loss = w_box * l_box + w_cls * l_cls + w_kpt * l_kpt + w_vis * l_vis
    return loss, [l_box.detach(), l_cls.detach(), l_kpt.detach(), l_vis.detach()]


def train(a):
    import torch
    import detector as D
    torch.set_num_threads(a.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    pr = PRESET
    seed = pr["seed"]
    D.set_seed(seed)
    ds = Data(cache_paths(a.work, False))
    net = build_net()
    nparam = sum(p.numel() for p in net.parameters())
    print(f"{nparam / 1e6:.3f} M parameters, {len(ds)} training frames, {sum(len(p) for p in ds.people)} workers", flush=True)
    decay = [p for p in net.parameters() if p.ndim > 1]
    no_decay = [p for p in net.parameters() if p.ndim <= 1]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": 5e-4 * 64}, {"params": no_decay, "weight_decay": 0.0}],
                            lr=pr["lr"])
    ema = D.EMA(net)
    total, bs = a.steps or 3000, pr["batch"]
    warm = min(300, total // 10)

    def lr_at(step):
        if step < warm:
            return pr["lr"] * (0.1 + 0.9 * step / warm)
        t = (step - warm) / max(1, total - warm)
        return pr["lr"] * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))

    run_dir = os.path.join(a.work, "run")
    os.makedirs(run_dir, exist_ok=True)
    ck_path = os.path.join(run_dir, "last.pt")
    step, elapsed, log = 0, 0.0, []
    schedule = [[0, total]]                 # [step, schedule length from that step on]
    if os.path.exists(ck_path):
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        net.load_state_dict(ck["model"])
        ema.ema.load_state_dict(ck["ema"])
        ema.updates = ck["ema_updates"]
        opt.load_state_dict(ck["opt"])
        step, elapsed, log = ck["step"], ck["elapsed"], ck["log"]
        schedule = ck.get("schedule", [[0, ck["total"]]])
        if a.steps is None:                 # --steps on a resume lengthens (or shortens) the schedule
            total = ck["total"]
        elif total != ck["total"]:
            schedule.append([step, total])
        print(f"resumed from {ck_path} at step {step}/{total}", flush=True)

    def save():
        torch.save({"model": net.state_dict(), "ema": ema.ema.state_dict(), "ema_updates": ema.updates,
                    "opt": opt.state_dict(), "step": step, "total": total, "schedule": schedule, "elapsed": elapsed, "log": log,
                    "preset": pr, "params": nparam, "n_train": len(ds),
                    "n_workers": sum(len(p) for p in ds.people), "caches": cache_paths(a.work, False)}, ck_path + ".tmp")
        os.replace(ck_path + ".tmp", ck_path)

    per_epoch = len(ds) // bs
    t_seg, t_save, budget_end = time.time(), time.time(), time.time() + 60 * a.minutes
    run = None
    net.train()
    while step < total and time.time() < budget_end:
        epoch = step // per_epoch
        perm = np.random.default_rng(seed * 1000 + epoch).permutation(len(ds))
        it = step % per_epoch
        rng = np.random.default_rng(seed * 1000003 + step)
        x, gt, mask, kps, has = make_batch(ds, perm[it * bs:(it + 1) * bs].tolist(), rng)
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        boxes, logits, kp = net(x)
        loss, parts = compute_loss(net, boxes, logits, kp, gt, mask, kps, has)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        ema.update(net)
        step += 1
        cur = np.array([loss.item()] + [float(p) for p in parts])
        run = cur if run is None else 0.95 * run + 0.05 * cur
        if step % 25 == 0:
            el = elapsed + time.time() - t_seg
            print(f"step {step}/{total} ep {epoch + 1} loss {run[0]:.3f} box {run[1]:.3f} cls {run[2]:.3f} "
                  f"kpt {run[3]:.4f} vis {run[4]:.3f} lr {lr_at(step):.2e} {el:.0f}s ({el / step:.2f}s/step)", flush=True)
        if time.time() - t_save > 60 or step == total:
            elapsed += time.time() - t_seg
            t_seg = t_save = time.time()
            log.append({"step": step, "loss": float(run[0]), "kpt": float(run[3]), "elapsed_s": round(elapsed, 1)})
            save()
    elapsed += time.time() - t_seg
    save()
    print(f"stopped at step {step}/{total}, {elapsed:.0f}s wall in all", flush=True)



# ----------------------------------------------------------------------------- export

METADATA = {   # Ultralytics-style, so `sitecap models import` reads it as a YOLO-pose export
    "description": "sitecap keypoints@v1 (models/train/keypoints.py)", "author": "sitecap",
    "task": "pose", "kpt_shape": "[17, 3]", "names": "{0: 'person'}", "imgsz": f"[{IN_H}, {IN_W}]",
    "stride": "32", "batch": "1"}


def load_ema(work):
    import torch
    ck = torch.load(os.path.join(work, "run", "last.pt"), map_location="cpu", weights_only=False)
    net = build_net(ck["preset"])
    net.load_state_dict(ck["ema"])
    net.eval()
    return net, ck


def export(a):
    import onnx
    import onnxruntime as ort
    import torch
    torch.set_num_threads(a.threads)
    net, ck = load_ema(a.work)
    net.export_mode = True
    net.body.anchors(IN_H, IN_W, torch.device("cpu"))     # constants in the graph
    os.makedirs(a.out, exist_ok=True)
    path = os.path.join(a.out, "model.onnx")
    torch.onnx.export(net, torch.zeros(1, 3, IN_H, IN_W), path, opset_version=17, input_names=["images"],
                      output_names=["output0"], dynamo=False, do_constant_folding=True)
    m = onnx.load(path)
    for k, v in METADATA.items():
        m.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(m)
    onnx.save(m, path)
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    ds = Data(cache_paths(a.work, True))
    worst = {"box": 0.0, "score": 0.0, "kp_xy": 0.0, "kp_vis": 0.0}
    with torch.no_grad():
        for i in range(0, len(ds), len(ds) // 8)[:8]:
            x = make_batch(ds, [i], None)[0]
            ref = net(x).numpy()
            got = sess.run(["output0"], {"images": x.numpy()})[0]
            assert got.shape == ref.shape == (1, 5 + 3 * K, anchor_count()), (got.shape, ref.shape)
            d = np.abs(got - ref)[0]
            worst["box"] = max(worst["box"], float(d[:4].max()))
            worst["score"] = max(worst["score"], float(d[4].max()))
            worst["kp_xy"] = max(worst["kp_xy"], float(np.delete(d[5:], slice(2, None, 3), 0).max()))
            worst["kp_vis"] = max(worst["kp_vis"], float(d[7::3].max()))
    print(f"exported {path}: {os.path.getsize(path) / 1e6:.2f} MB; onnxruntime vs PyTorch on 8 held-out frames, "
          f"max abs diff {json.dumps(worst)}", flush=True)
    json.dump(worst, open(os.path.join(a.work, "export-check.json"), "w"))
    return worst


# ----------------------------------------------------------------------------- evaluation

def nms(boxes, scores, iou_thr):
    """Greedy NMS (xyxy), highest score first, ties in anchor order (as replay's)."""
    order = sorted(range(len(scores)), key=lambda i: (-scores[i], i))
    keep = []
    for i in order:
        if all(box_iou(boxes[i], boxes[k]) <= iou_thr for k in keep):
            keep.append(i)
    return keep


def box_iou(a, b):
    ix = min(a[2], b[2]) - max(a[0], b[0])
    iy = min(a[3], b[3]) - max(a[1], b[1])
    if ix <= 0 or iy <= 0:
        return 0.0
    i = ix * iy
    return i / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - i)


def people_of(out, score_thr=0.25, iou_thr=0.45):
    """The model's output [56, N] -> people (box xyxy, score, keypoints [17, 3]) in frame pixels."""
    keep = np.nonzero(out[4] >= score_thr)[0]
    cx, cy, w, h = out[0, keep], out[1, keep], out[2, keep], out[3, keep]
    boxes = np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)
    kept = nms(boxes.tolist(), out[4, keep].tolist(), iou_thr)
    res = []
    for j in kept:
        kp = out[5:, keep[j]].reshape(K, 3).astype(np.float64)
        kp[:, 0] = (kp[:, 0] - PAD_X) / SCALE
        kp[:, 1] = (kp[:, 1] - PAD_Y) / SCALE
        b = boxes[j].astype(np.float64)
        b = np.array([(b[0] - PAD_X) / SCALE, (b[1] - PAD_Y) / SCALE, (b[2] - PAD_X) / SCALE, (b[3] - PAD_Y) / SCALE])
        res.append((b, float(out[4, keep[j]]), kp))
    return res


def match(true_boxes, pred_boxes, min_iou=0.5):
    """Greedy one-to-one matching by IoU, best first: [(true, pred)]."""
    cand = sorted(((box_iou(t, p), i, j) for i, t in enumerate(true_boxes) for j, p in enumerate(pred_boxes)
                   if box_iou(t, p) >= min_iou), key=lambda c: (-c[0], c[1], c[2]))
    ut, up, out = set(), set(), []
    for _, i, j in cand:
        if i in ut or j in up:
            continue
        ut.add(i)
        up.add(j)
        out.append((i, j))
    return out


def score_set(sess, ds):
    """Per held-out set: true people with keypoints, matched ones, missed ones; PCK@0.1, @0.2 of
    the torso and mean pixel error of the 12 limb keypoints (COCO 5-16) of the matched people;
    the same with left and right swapped where that is closer (the renders do not tell a
    person's left from right), and the visibility accuracy; ms/frame."""
    errs, torsos, swapped_errs, times = [], [], [], []
    n_true = n_matched = n_false = vis_ok = vis_n = 0
    for i in range(len(ds)):
        x = ds.image(i).astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        t0 = time.perf_counter()
        out = sess.run(["output0"], {"images": x})[0][0]
        times.append(time.perf_counter() - t0)
        pred = people_of(out)
        truth = [p for p in ds.people[i] if p["kp"] is not None]
        tb = [[(v - o) / SCALE for v, o in zip(p["box"], (PAD_X, PAD_Y, PAD_X, PAD_Y))] for p in truth]
        m = match(tb, [p[0].tolist() for p in pred])
        n_true += len(truth)
        n_matched += len(m)
        # predictions matched to no true person with keypoints (nor to one without)
        others = [[(v - o) / SCALE for v, o in zip(p["box"], (PAD_X, PAD_Y, PAD_X, PAD_Y))] for p in ds.people[i] if p["kp"] is None]
        used = {j for _, j in m} | {j for _, j in match(others, [p[0].tolist() for p in pred])}
        n_false += len(pred) - len(used)
        for ti, pj in m:
            t = np.array(truth[ti]["kp"], np.float64)
            t[:, 0] = (t[:, 0] - PAD_X) / SCALE
            t[:, 1] = (t[:, 1] - PAD_Y) / SCALE
            p = pred[pj][2]
            torso = np.linalg.norm(0.5 * (t[5, :2] + t[6, :2]) - 0.5 * (t[11, :2] + t[12, :2]))
            e = np.linalg.norm(p[LIMB_KPS, :2] - t[LIMB_KPS, :2], axis=1)
            es = np.linalg.norm(p[PC.FLIP][LIMB_KPS, :2] - t[LIMB_KPS, :2], axis=1)
            v = t[LIMB_KPS, 2] > 0.5                   # scored: the true keypoints inside the frame
            errs.append(np.where(v, e, np.nan))
            swapped_errs.append(min(e[v].mean(), es[v].mean()) if v.any() else np.nan)
            torsos.append(torso)
            vis_ok += int(((p[:, 2] >= 0.5) == (t[:, 2] > 0.5)).sum())
            vis_n += K
    e = np.array(errs).reshape(-1, len(LIMB_KPS))
    tor = np.array(torsos)[:, None]
    ok = np.isfinite(e)
    pck = lambda f: float(((e <= f * tor) & ok).sum() / max(ok.sum(), 1))     # noqa: E731
    per_kp = {PC.COCO[k]: round(float(np.nanmean(e[:, i])), 2) for i, k in enumerate(LIMB_KPS)} if len(e) else {}
    return {"frames": len(ds), "true_people": n_true, "matched": n_matched, "missed": n_true - n_matched,
            "false_people": n_false, "scored_keypoints": int(ok.sum()),
            "pck_0_1_torso": pck(0.1), "pck_0_2_torso": pck(0.2), "pck_0_5_torso": pck(0.5),
            "mean_px_limbs": float(np.nanmean(e)) if ok.any() else 0.0,
            "mean_px_limbs_lr_swap_allowed": float(np.nanmean(swapped_errs)) if ok.any() else 0.0,
            "visibility_accuracy": vis_ok / max(vis_n, 1),
            "median_torso_px": float(np.median(tor)) if len(e) else 0.0,
            "mean_px_per_keypoint": per_kp,
            "ms_per_frame_median": 1000 * float(np.median(times))}


def evaluate(a):
    import onnxruntime as ort
    path = os.path.join(a.out, "model.onnx")
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = 1
    sess = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    res = {}
    for name, _, _, _ in sessions(True):
        res[name] = score_set(sess, Data([os.path.join(a.work, "cache", name)]))
        print(name, json.dumps(res[name]), flush=True)
    json.dump(res, open(os.path.join(a.work, "eval.json"), "w"), indent=1)
    _, ck = load_ema(a.work)
    write_card(a, path, ck, res, json.load(open(os.path.join(a.work, "export-check.json"))))



def write_card(a, onnx_path, ck, res, check):
    sha = hashlib.sha256(open(onnx_path, "rb").read()).hexdigest()
    pr = ck["preset"]
    train_names = [n for n, _, _, _ in sessions(False)]
    lines = []
    for name, r in res.items():
        lines.append(f"\n[validation.{name.replace('-', '_')}]")
        for k, v in r.items():
            if isinstance(v, dict):
                v = "{ " + ", ".join(f"{kk} = {vv}" for kk, vv in v.items()) + " }"
            elif isinstance(v, float):
                v = f"{v:.4f}"
            lines.append(f"{k} = {v}")
    text = f"""name = "keypoints"
version = "v1"
sha256 = "{sha}"
task = "keypoints"
description = "sitecap reference 2D keypoint model v1: one person class and 17 COCO keypoints per anchor in the YOLOv8-pose layout; detector@v2's compact anchor-free YOLO-style backbone and PAN neck with box, person-score and keypoint heads ({ck['params'] / 1e6:.2f} M parameters), trained from scratch on simulated fixed-camera renders (cobot and cctv views of workers)"
classes = ["person"]
trained_by = "models/train/keypoints.py"
evaluated_by = "models/train/keypoints.py evaluate"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

[input]
name = "images"
shape = [1, 3, {IN_H}, {IN_W}]
dtype = "float32"
layout = "NCHW"
color = "RGB"
range = [0.0, 1.0]
preprocess = "letterbox"        # sitecap's: INTER_LINEAR keeping the aspect ratio, pad 114 split evenly

[input.letterbox]
source_size = [{SRC_W}, {SRC_H}]   # width, height of the frames it was trained on
scale = "min({IN_W} / frame_width, {IN_H} / frame_height)"   # {SCALE} for 1280x720
resized_size = [{round(SRC_W * SCALE)}, {round(SRC_H * SCALE)}]
pad = "centered ({PAD_Y} rows top, {PAD_Y} bottom for 1280x720)"
pad_value = 114
unletterbox = "frame = (input - pad_offset) / scale"

[output]
name = "output0"
shape = [1, {5 + 3 * K}, {anchor_count()}]
dtype = "float32"
layout = "yolov8-pose"          # rows 0-3 cx, cy, w, h (input px); row 4 person score; then 17 x (x, y, visibility)
scores = "sigmoid"              # person score and keypoint visibility already in [0, 1]
nms = false
strides = [8, 16, 32]           # anchor points row-major per level, levels in this order

[keypoints]
count = {K}
dims = 3
order = "coco17"
names = {json.dumps(PC.COCO)}
visibility = "sigmoid; trained as: the true keypoint lies inside the frame (the simulator has no occlusion flag)"

[training]
data = "sitecap simulate --export-yolo frames and the annotation layer: workers' boxes (/gt/<cam>/objects) and COCO-17 keypoints from /gt/<cam>/poses (pose_coco.py's mapping: limbs = the Human3.6M joints of the same name, face points on the head projected with fitted intrinsics)"
sessions = {json.dumps(train_names)}
scenes = "pose.py's random fixed-camera scenarios (cctv/cobot camera 2-6 m up aimed 4-20 m away, hfov 45-80 deg, 10-16 workers standing, walking, bending, reaching, lifting, CMU mocap 131_01/131_02) at 1280x720, 60 s, every {SCENE_STEP}rd frame, seeded blur 0-1, noise 0-3, illumination 0-0.1; plus the shipped cobot scenario, every frame"
frames = {ck['n_train']}
workers = {ck['n_workers']}
seed = {pr['seed']}
steps = {ck['step']}
schedule = {json.dumps(ck.get('schedule', [[0, ck['total']]]))}   # [step, cosine schedule length from then on]: changed on resumes
batch = {pr['batch']}
lr = {pr['lr']}
optimizer = "AdamW, cosine schedule, EMA of weights (exported); detector.py's task-aligned assignment (top-10, one class)"
loss = "7.5 GIoU + 0.5 BCE score + 10 L1 of the keypoints in units of the person's box height (true keypoints inside the frame) + 1 BCE visibility, on the positives"
augment = "horizontal flip (left/right keypoints swapped), brightness/contrast jitter"
input_size = [{IN_W}, {IN_H}]
widths = {list(pr['widths'])}
neck = {list(pr['neck'])}
head = {list(pr['head'])}
depth = {list(pr['depth'])}
wall_time_s = {ck['elapsed']:.0f}
hardware = "this 2-core machine (shared with other builds), CPU, 1 thread"
from_scratch = true

[validation]
held_out = "sessions never trained on: the shipped cobot scenario seed 101, and pose.py's held-out scenarios 101-102 (with the held-out mocap hop 131_03); onnxruntime, 1 thread"
decode = "person score >= 0.25, greedy NMS IoU 0.45 (the shipped pipeline's thresholds); a true worker with keypoints is matched to a predicted person at box IoU >= 0.5, greedy, best first"
metric = "PCK@f of the torso: a limb keypoint (COCO 5-16: shoulders, elbows, wrists, hips, knees, ankles) is correct when its error is at most f x the distance from the true shoulder midpoint to the true hip midpoint; mean_px_limbs: the mean pixel error (1280x720 frame pixels) of those keypoints; matched people only, true keypoints inside the frame; missed = true people with no match"
lr_swap_note = "mean_px_limbs_lr_swap_allowed takes per person the smaller of the error and the error with left and right swapped: the renders give little to tell a worker's left from right"
onnxruntime_vs_torch_max_abs = {{ box_px = {check['box']:.1e}, score = {check['score']:.1e}, keypoint_px = {check['kp_xy']:.1e}, visibility = {check['kp_vis']:.1e} }}
""" + "\n".join(lines) + "\n"
    open(os.path.join(a.out, "card.toml"), "w").write(text)
    print(f"wrote {os.path.join(a.out, 'card.toml')}")



def crosscheck(run_path, gt_path):
    """The same scores from a replay run's /run/<cam>/keypoints (the Rust stage: its letterbox,
    decode, NMS and matching to tracked workers) against the session's annotation layer: each
    recorded person's box is matched to a true worker box at IoU >= 0.5."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    boxes, poses = read_layer(gt_path)
    kps, _ = coco_keypoints(poses)
    ts_frame = {}
    with open(gt_path, "rb") as f:
        for _, ch, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if ch.topic.endswith("/objects"):
                ts_frame[d.frame.timestamp_ns] = d.frame.frame_index
    errs, torsos, n_true, n_matched = [], [], 0, 0
    with open(run_path, "rb") as f:
        for _, ch, _, d in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if not ch.topic.endswith("/keypoints"):
                continue
            fr = ts_frame[d.frame.timestamp_ns]
            truth = [(tid, b) for tid, b in sorted(boxes.get(fr, {}).items()) if tid in kps.get(fr, {})]
            n_true += len(truth)
            pred = [w for w in d.workers if len(w.keypoints) == K]
            tb = [[x, y, x + w, y + h] for _, (x, y, w, h) in truth]
            pb = [[w.box.x, w.box.y, w.box.x + w.box.width, w.box.y + w.box.height] for w in pred]
            for ti, pj in match(tb, pb):
                n_matched += 1
                t = kps[fr][truth[ti][0]]
                p = np.array([(k.x, k.y) for k in pred[pj].keypoints])
                v = (t[LIMB_KPS, 0] >= 0) & (t[LIMB_KPS, 0] < SRC_W) & (t[LIMB_KPS, 1] >= 0) & (t[LIMB_KPS, 1] < SRC_H)
                e = np.linalg.norm(p[LIMB_KPS] - t[LIMB_KPS], axis=1)
                errs.append(np.where(v, e, np.nan))
                torsos.append(np.linalg.norm(0.5 * (t[5] + t[6]) - 0.5 * (t[11] + t[12])))
    e, tor = np.array(errs).reshape(-1, len(LIMB_KPS)), np.array(torsos)[:, None]
    ok = np.isfinite(e)
    res = {"true_people": n_true, "matched": n_matched, "missed": n_true - n_matched,
           "pck_0_1_torso": float(((e <= 0.1 * tor) & ok).sum() / max(ok.sum(), 1)),
           "mean_px_limbs": float(np.nanmean(e)) if ok.any() else 0.0}
    print(json.dumps(res))
    return res


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["data", "train", "export", "evaluate", "crosscheck"])
    ap.add_argument("--run", help="crosscheck: a replay run (RUN.mcap) with a keypoint stage")
    ap.add_argument("--gt", help="crosscheck: its session's annotation layer (GT.mcap)")
    ap.add_argument("--work", default="/tmp/kp1")
    ap.add_argument("--out", default=os.path.join(ROOT, "models/keypoints/v1"))
    ap.add_argument("--minutes", type=float, default=40.0, help="training wall-time budget (this run)")
    ap.add_argument("--steps", type=int, help="schedule length in steps (default 3000, or the checkpoint's)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    if a.what == "data":
        make_data(a.work)
    elif a.what == "train":
        train(a)
    elif a.what == "export":
        export(a)
    elif a.what == "crosscheck":
        crosscheck(a.run, a.gt)
    else:
        evaluate(a)


if __name__ == "__main__":
    main()
