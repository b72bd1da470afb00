#!/usr/bin/env python3
"""Reference object detector for sitecap: a compact anchor-free YOLO-style network.

Plain PyTorch (no ultralytics). Trains from scratch on `sitecap simulate --export-yolo`
data, exports to ONNX in the YOLOv8 layout and verifies the export with onnxruntime.

Contract of the exported model (the replay engine implements exactly this):
  input  `images`  float32 [1, 3, 384, 640], RGB, [0, 1]; a 1280x720 frame is scaled by 0.5
         (2x2 area average) to 640x360 and padded to 384 rows, 12 rows top and 12 bottom,
         with the value 114/255.
  output `output0` float32 [1, 4 + 6, 5040]: rows 0-3 box cx, cy, w, h in input pixels,
         rows 4-9 per-class sigmoid scores; no NMS. Anchor points: strides 8, 16, 32,
         row-major per level (80x48, 40x24, 20x12), level order 8, 16, 32.

Sub-commands (run by hand, never in CI):
  cache    decode + letterbox a YOLO export into a uint8 cache (fast training input)
  train    train a version preset (v1 | v2 | v3), with checkpoint/resume
  export   export the EMA weights of a checkpoint to ONNX (opset 17) and verify with ORT
  scenarios  write random-layout scenario files (extra training data used by v2)

v3 is v2's network fine-tuned (`train --version v3 --init-onnx ../detector/v2/model.onnx`)
on close views (cobot, approach-cctv) and a subset of v2's busy-site data (models/train/README.md).
The v2 checkpoint was not kept, so the weights come from v2's ONNX export, whose
convolutions have the BatchNorm folded in: each ConvBN gets the folded kernel, and its
BatchNorm becomes the identity plus the folded bias (mean 0, var 1 - eps, scale 1), kept in
eval mode during fine-tuning (frozen statistics; its scale and shift still learn).
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import random
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

CLASSES = ["worker", "excavator", "wheel loader", "truck", "robot", "footing"]
NC = len(CLASSES)
IN_W, IN_H = 640, 384          # network input (W, H)
SRC_W, SRC_H = 1280, 720       # simulator frames
SCALE = 0.5                    # min(640/1280, 384/720)
PAD_TOP = (IN_H - int(SRC_H * SCALE)) // 2   # 12
PAD_VALUE = 114
STRIDES = (8, 16, 32)

# Version presets. v1: narrower and shorter-trained; v2: wider and longer-trained.
PRESETS = {
    "v1": dict(widths=(16, 24, 32, 64, 96), neck=(32, 48), head=(24, 32, 48), depth=(1, 1, 1),
               epochs=4, batch=8, lr=3e-3, seed=1),
    "v2": dict(widths=(16, 32, 48, 96, 128), neck=(48, 64), head=(32, 48, 64), depth=(1, 2, 1),
               epochs=4, batch=8, lr=3e-3, seed=2),
    # v2's network, fine-tuned from v2's weights (--init-onnx) at a lower rate
    "v3": dict(widths=(16, 32, 48, 96, 128), neck=(48, 64), head=(32, 48, 64), depth=(1, 2, 1),
               epochs=1, batch=8, lr=1e-3, seed=3),
}


# --------------------------------------------------------------------------------------
# Data
# --------------------------------------------------------------------------------------

def letterbox_frame(img_rgb_u8: np.ndarray) -> np.ndarray:
    """1280x720 RGB uint8 -> 640x384 RGB uint8: 2x2 area average, pad 12 rows top/bottom."""
    h, w, _ = img_rgb_u8.shape
    assert (w, h) == (SRC_W, SRC_H), (w, h)
    s = img_rgb_u8.reshape(SRC_H // 2, 2, SRC_W // 2, 2, 3).astype(np.uint16).sum(axis=(1, 3))
    small = ((s + 2) // 4).astype(np.uint8)
    out = np.full((IN_H, IN_W, 3), PAD_VALUE, np.uint8)
    out[PAD_TOP:PAD_TOP + SRC_H // 2] = small
    return out


def load_frame(path: str) -> np.ndarray:
    from PIL import Image
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def read_labels(path: str) -> np.ndarray:
    """YOLO label file -> [K, 5] (cls, x1, y1, x2, y2) in letterboxed input pixels."""
    rows = []
    if os.path.exists(path):
        with open(path) as f:
            for line in f:
                p = line.split()
                if len(p) < 5:
                    continue
                c, cx, cy, w, h = int(p[0]), *map(float, p[1:5])
                cx, cy, w, h = cx * SRC_W * SCALE, cy * SRC_H * SCALE + PAD_TOP, w * SRC_W * SCALE, h * SRC_H * SCALE
                rows.append((c, cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2))
    return np.array(rows, np.float32).reshape(-1, 5)


def list_split(export_dirs: list[str], splits: list[str]) -> list[tuple[str, str]]:
    items = []
    for d in export_dirs:
        for sp in splits:
            for img in sorted(glob.glob(os.path.join(d, "images", sp, "*.jpg"))):
                lab = os.path.join(d, "labels", sp, Path(img).stem + ".txt")
                items.append((img, lab))
    return items


def build_cache(export_dirs: list[str], splits: list[str], out_prefix: str, every: int = 1) -> None:
    """Writes OUT.u8 (memmap [N, 384, 640, 3]), OUT.json (paths, labels); every: keep every
    N-th frame of each export directory (in file order)."""
    items = [it for d in export_dirs for it in list_split([d], splits)[::every]]
    os.makedirs(os.path.dirname(os.path.abspath(out_prefix)), exist_ok=True)
    n = len(items)
    assert n > 0, "no images found"
    mm = np.lib.format.open_memmap(out_prefix + ".npy", mode="w+", dtype=np.uint8,
                                   shape=(n, IN_H, IN_W, 3))
    labels = []
    t0 = time.time()
    for i, (img, lab) in enumerate(items):
        mm[i] = letterbox_frame(load_frame(img))
        labels.append(read_labels(lab).tolist())
        if i % 500 == 0:
            print(f"  cache {i}/{n} {time.time() - t0:.0f}s", flush=True)
    mm.flush()
    with open(out_prefix + ".json", "w") as f:
        json.dump({"dirs": export_dirs, "splits": splits, "images": [a for a, _ in items],
                   "labels": labels}, f)
    print(f"cached {n} images -> {out_prefix}.npy ({time.time() - t0:.0f}s)")


class CachedSet:
    """One or several caches (prefixes) seen as one data set."""
    def __init__(self, prefix):
        prefixes = [prefix] if isinstance(prefix, str) else list(prefix)
        self.parts, self.paths, self.labels, self.index = [], [], [], []
        for k, pre in enumerate(prefixes):
            self.parts.append(np.load(pre + ".npy", mmap_mode="r"))
            with open(pre + ".json") as f:
                meta = json.load(f)
            self.paths += meta["images"]
            self.labels += [np.array(l, np.float32).reshape(-1, 5) for l in meta["labels"]]
            self.index += [(k, i) for i in range(len(meta["images"]))]
        self.images = self

    def __getitem__(self, i):
        k, j = self.index[i]
        return self.parts[k][j]

    def __len__(self):
        return len(self.paths)


def make_batch(ds: CachedSet, idx: list[int], rng: np.random.Generator | None):
    """-> images float [B,3,H,W] in [0,1], gt [B,G,5] (cls,x1,y1,x2,y2), mask [B,G]."""
    imgs = np.stack([ds.images[i] for i in idx]).astype(np.float32) / 255.0   # B,H,W,3
    labs = [ds.labels[i].copy() for i in idx]
    if rng is not None:
        for b in range(len(idx)):
            if rng.random() < 0.5:   # horizontal flip
                imgs[b] = imgs[b, :, ::-1]
                l = labs[b]
                x1 = IN_W - l[:, 3]
                x2 = IN_W - l[:, 1]
                l[:, 1], l[:, 3] = x1, x2
            # photometric jitter on the image area only (keep the pad value exact)
            a = rng.uniform(0.75, 1.25)
            bshift = rng.uniform(-0.08, 0.08)
            area = imgs[b, PAD_TOP:IN_H - PAD_TOP]
            np.clip(area * a + bshift, 0.0, 1.0, out=area)
    g = max(1, max(len(l) for l in labs))
    gt = np.zeros((len(idx), g, 5), np.float32)
    mask = np.zeros((len(idx), g), bool)
    for b, l in enumerate(labs):
        gt[b, :len(l)] = l
        mask[b, :len(l)] = True
    x = torch.from_numpy(np.ascontiguousarray(imgs.transpose(0, 3, 1, 2)))
    return x, torch.from_numpy(gt), torch.from_numpy(mask)


# --------------------------------------------------------------------------------------
# Network
# --------------------------------------------------------------------------------------

def _init_torch():
    pass


def build_model(widths, neck, head, depth):
    _init_torch()

    class ConvBN(nn.Module):
        def __init__(self, ci, co, k=3, s=1):
            super().__init__()
            self.conv = nn.Conv2d(ci, co, k, s, k // 2, bias=False)
            self.bn = nn.BatchNorm2d(co, eps=1e-3, momentum=0.03)
            self.act = nn.ReLU(inplace=True)

        def forward(self, x):
            return self.act(self.bn(self.conv(x)))

    class Bottleneck(nn.Module):
        def __init__(self, c):
            super().__init__()
            self.a = ConvBN(c, c, 3)
            self.b = ConvBN(c, c, 3)

        def forward(self, x):
            return x + self.b(self.a(x))

    class CSP(nn.Module):
        """Split into two halves, run bottlenecks on one, concatenate, fuse with 1x1."""
        def __init__(self, c, n):
            super().__init__()
            h = c // 2
            self.split = ConvBN(c, 2 * h, 1)
            self.blocks = nn.Sequential(*[Bottleneck(h) for _ in range(n)])
            self.fuse = ConvBN(2 * h, c, 1)
            self.h = h

        def forward(self, x):
            y = self.split(x)
            a, b = y[:, :self.h], y[:, self.h:]
            return self.fuse(torch.cat([a, self.blocks(b)], 1))

    class Head(nn.Module):
        """Decoupled head for one level: box branch (4) and class branch (NC)."""
        def __init__(self, c, m):
            super().__init__()
            self.box = nn.Sequential(ConvBN(c, m, 3), nn.Conv2d(m, 4, 1))
            self.cls = nn.Sequential(ConvBN(c, m, 3), nn.Conv2d(m, NC, 1))
            nn.init.constant_(self.cls[-1].bias, -math.log((1 - 0.01) / 0.01))
            nn.init.zeros_(self.box[-1].bias)
            nn.init.normal_(self.box[-1].weight, std=0.01)

        def forward(self, x):
            return torch.cat([self.box(x), self.cls(x)], 1)

    class Detector(nn.Module):
        """Backbone /4 stem + CSP stages at /8 /16 /32; top-down FPN with a bottom-up path
        (PAN-lite); one decoupled head per level. The /8 path is kept narrow: it is the
        costly resolution and it only has to find small objects (workers, robots)."""
        def __init__(self):
            super().__init__()
            c1, c2, c3, c4, c5 = widths
            n3, n = neck
            h3, h4, h5 = head
            self.stem = nn.Sequential(ConvBN(3, c1, 3, 2), ConvBN(c1, c2, 3, 2))    # /4
            self.s8 = nn.Sequential(ConvBN(c2, c3, 3, 2), CSP(c3, depth[0]))          # /8
            self.s16 = nn.Sequential(ConvBN(c3, c4, 3, 2), CSP(c4, depth[1]))         # /16
            self.s32 = nn.Sequential(ConvBN(c4, c5, 3, 2), CSP(c5, depth[2]))         # /32
            self.lat5 = ConvBN(c5, n, 1)
            self.lat4 = ConvBN(c4, n, 1)
            self.lat3 = ConvBN(c3, n3, 1)
            self.red4 = ConvBN(n, n3, 1)
            self.out4 = ConvBN(n, n, 3)
            self.down3 = ConvBN(n3, n, 3, 2)   # bottom-up path
            self.down4 = ConvBN(n, n, 3, 2)
            self.out4b = ConvBN(n, n, 3)
            self.out5b = ConvBN(n, n, 3)
            self.heads = nn.ModuleList([Head(n3, h3), Head(n, h4), Head(n, h5)])
            self.export_mode = False
            self._anchor_cache = {}

        def anchors(self, h, w, device):
            key = (h, w, str(device))
            if key not in self._anchor_cache:
                pts, strides = [], []
                for s in STRIDES:
                    gy, gx = torch.meshgrid(torch.arange(h // s, dtype=torch.float32),
                                            torch.arange(w // s, dtype=torch.float32), indexing="ij")
                    p = torch.stack([(gx.reshape(-1) + 0.5) * s, (gy.reshape(-1) + 0.5) * s], 1)
                    pts.append(p)
                    strides.append(torch.full((p.shape[0], 1), float(s)))
                self._anchor_cache[key] = (torch.cat(pts).to(device), torch.cat(strides).to(device))
            return self._anchor_cache[key]

        def raw(self, x):
            f4 = self.stem(x)
            f8 = self.s8(f4)
            f16 = self.s16(f8)
            f32 = self.s32(f16)
            p5 = self.lat5(f32)
            p4 = self.lat4(f16) + F.interpolate(p5, scale_factor=2.0, mode="nearest")
            n3 = self.lat3(f8) + F.interpolate(self.red4(p4), scale_factor=2.0, mode="nearest")
            n4 = self.out4b(self.out4(p4) + self.down3(n3))
            n5 = self.out5b(p5 + self.down4(n4))
            outs = [h(f) for h, f in zip(self.heads, (n3, n4, n5))]
            b = x.shape[0]
            return torch.cat([o.reshape(b, 4 + NC, -1) for o in outs], 2)   # B, 4+NC, N

        def decode(self, raw, h, w):
            """raw [B,4+NC,N] -> boxes cxcywh [B,4,N] in input pixels, logits [B,NC,N]."""
            pts, st = self.anchors(h, w, raw.device)
            pts, st = pts.t().unsqueeze(0), st.t().unsqueeze(0)      # 1,2,N and 1,1,N
            off = (torch.sigmoid(raw[:, 0:2]) * 2.0 - 1.0) * 2.0 * st  # +-2 strides
            wh = torch.exp(torch.clamp(raw[:, 2:4], max=6.0)) * st
            return torch.cat([pts + off, wh], 1), raw[:, 4:]

        def forward(self, x):
            h, w = x.shape[2], x.shape[3]
            boxes, logits = self.decode(self.raw(x), h, w)
            if self.export_mode:
                return torch.cat([boxes, torch.sigmoid(logits)], 1)
            return boxes, logits

    return Detector()


# --------------------------------------------------------------------------------------
# Assignment and losses
# --------------------------------------------------------------------------------------

def cxcywh_to_xyxy(b):
    return torch.stack([b[..., 0] - b[..., 2] / 2, b[..., 1] - b[..., 3] / 2,
                        b[..., 0] + b[..., 2] / 2, b[..., 1] + b[..., 3] / 2], -1)


def box_iou_pairwise(a, b, giou=False, eps=1e-7):
    """a, b: [..., 4] xyxy (broadcast) -> IoU (or GIoU) [...]."""
    ix1 = torch.maximum(a[..., 0], b[..., 0])
    iy1 = torch.maximum(a[..., 1], b[..., 1])
    ix2 = torch.minimum(a[..., 2], b[..., 2])
    iy2 = torch.minimum(a[..., 3], b[..., 3])
    inter = (ix2 - ix1).clamp(min=0) * (iy2 - iy1).clamp(min=0)
    area_a = (a[..., 2] - a[..., 0]).clamp(min=0) * (a[..., 3] - a[..., 1]).clamp(min=0)
    area_b = (b[..., 2] - b[..., 0]).clamp(min=0) * (b[..., 3] - b[..., 1]).clamp(min=0)
    union = area_a + area_b - inter + eps
    iou = inter / union
    if not giou:
        return iou
    cw = torch.maximum(a[..., 2], b[..., 2]) - torch.minimum(a[..., 0], b[..., 0])
    ch = torch.maximum(a[..., 3], b[..., 3]) - torch.minimum(a[..., 1], b[..., 1])
    carea = cw * ch + eps
    return iou - (carea - union) / carea


def assign(pred_xyxy, scores, pts, st, gt, mask, topk=10, radius=1.5, alpha=1.0, beta=6.0):
    """Task-aligned top-k assignment with a centre-neighbourhood candidate set.

    pred_xyxy [B,N,4], scores [B,N,C] (sigmoid, detached), pts [N,2], st [N,1],
    gt [B,G,5] (cls, xyxy), mask [B,G].
    Candidates of a ground-truth box: anchor points within `radius` strides of its centre
    (on every level). Among them the top-k by score^alpha * IoU^beta are positives; an anchor
    claimed by several boxes goes to the one it overlaps most.
    Returns fg [B,N] bool, target boxes [B,N,4], target scores [B,N,C].
    """
    with torch.no_grad():
        B, N, _ = pred_xyxy.shape
        G = gt.shape[1]
        gbox = gt[..., 1:5]                                  # B,G,4
        gcls = gt[..., 0].long().clamp(0, NC - 1)            # B,G
        gc = (gbox[..., :2] + gbox[..., 2:]) / 2             # B,G,2
        d = (pts.view(1, 1, N, 2) - gc.view(B, G, 1, 2)).abs()   # B,G,N,2
        lim = radius * st.view(1, 1, N, 1)
        cand = (d < lim).all(-1) & mask.unsqueeze(-1)        # B,G,N
        iou = box_iou_pairwise(gbox.unsqueeze(2), pred_xyxy.unsqueeze(1)).clamp(min=0)  # B,G,N
        sc = torch.gather(scores.permute(0, 2, 1), 1, gcls.unsqueeze(-1).expand(B, G, N))  # B,G,N
        metric = sc.pow(alpha) * iou.pow(beta) * cand
        k = min(topk, N)
        top_v, top_i = metric.topk(k, dim=-1)
        sel = torch.zeros_like(cand)
        sel.scatter_(-1, top_i, True)
        # the candidates (ties of zero metric early in training) still count when chosen by topk
        pos = sel & cand                                      # B,G,N
        # resolve anchors claimed by several boxes: keep the highest IoU
        multi = pos.sum(1, keepdim=True) > 1                  # B,1,N
        if multi.any():
            best = torch.where(pos, iou, torch.full_like(iou, -1)).argmax(1, keepdim=True)  # B,1,N
            onehot = torch.zeros_like(pos).scatter_(1, best, True)
            pos = torch.where(multi, onehot & pos, pos)
        fg = pos.any(1)                                       # B,N
        gidx = pos.float().argmax(1)                          # B,N
        tbox = torch.gather(gbox, 1, gidx.unsqueeze(-1).expand(B, N, 4))
        tcls = torch.gather(gcls, 1, gidx)
        # normalised alignment targets (per box: scaled so its best anchor gets its best IoU)
        m = metric * pos
        mmax = m.amax(-1, keepdim=True)
        imax = (iou * pos).amax(-1, keepdim=True)
        norm = (m / (mmax + 1e-9) * imax).amax(1)             # B,N
        tscore = torch.zeros(B, N, NC, device=gt.device)
        tscore.scatter_(-1, tcls.unsqueeze(-1), norm.unsqueeze(-1))
        tscore = tscore * fg.unsqueeze(-1)
        return fg, tbox, tscore


def compute_loss(model, boxes, logits, gt, mask, w_box=7.5, w_cls=0.5):
    B = boxes.shape[0]
    pts, st = model.anchors(IN_H, IN_W, boxes.device)
    pbox = cxcywh_to_xyxy(boxes.permute(0, 2, 1))        # B,N,4
    plog = logits.permute(0, 2, 1)                         # B,N,C
    fg, tbox, tscore = assign(pbox.detach(), plog.detach().sigmoid(), pts, st, gt, mask)
    tsum = tscore.sum().clamp(min=1.0)
    l_cls = F.binary_cross_entropy_with_logits(plog, tscore, reduction="sum") / tsum
    if fg.any():
        wgt = tscore.sum(-1)[fg]
        giou = box_iou_pairwise(pbox[fg], tbox[fg], giou=True)
        l_box = ((1.0 - giou) * wgt).sum() / tsum
    else:
        l_box = pbox.sum() * 0.0
    return w_box * l_box + w_cls * l_cls, l_box.detach(), l_cls.detach(), int(fg.sum())


# --------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------

class EMA:
    def __init__(self, model, decay=0.9995, tau=400):
        import copy
        self.ema = copy.deepcopy(model).eval()
        for p in self.ema.parameters():
            p.requires_grad_(False)
        self.decay, self.tau, self.updates = decay, tau, 0

    def update(self, model):
        self.updates += 1
        d = self.decay * (1 - math.exp(-self.updates / self.tau))
        with torch.no_grad():
            msd = model.state_dict()
            for k, v in self.ema.state_dict().items():
                if v.dtype.is_floating_point:
                    v.mul_(d).add_(msd[k].detach(), alpha=1 - d)
                else:
                    v.copy_(msd[k])


def load_onnx_weights(model, onnx_path):
    """Loads an export of the same network: its Conv nodes (BatchNorm folded in) are named
    after the modules (/stem/stem.0/conv/Conv); a ConvBN gets the folded kernel, and its
    BatchNorm becomes the identity plus the folded bias (eval-mode statistics)."""
    import onnx
    from onnx import numpy_helper
    m = onnx.load(onnx_path)
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    mods = dict(model.named_modules())
    done = 0
    with torch.no_grad():
        for n in m.graph.node:
            if n.op_type != "Conv":
                continue
            # /s8/s8.1/blocks/blocks.0/a/conv/Conv_output_0 -> s8.1.blocks.0.a.conv
            seg = n.output[0].strip("/").split("/")[:-1]
            path = ".".join(a for a, b in zip(seg, seg[1:] + [""]) if not b.startswith(a + "."))
            conv = mods[path]
            w, b = (torch.from_numpy(init[n.input[1]].copy()), torch.from_numpy(init[n.input[2]].copy()))
            assert conv.weight.shape == w.shape, (path, conv.weight.shape, w.shape)
            conv.weight.copy_(w)
            if conv.bias is not None:
                conv.bias.copy_(b)
            else:
                bn = mods[path.rsplit(".", 1)[0] + ".bn"]
                bn.weight.fill_(1.0)
                bn.bias.copy_(b)
                bn.running_mean.zero_()
                bn.running_var.fill_(1.0 - bn.eps)
            done += 1
    n_conv = sum(isinstance(x, nn.Conv2d) for x in model.modules())
    assert done == n_conv, f"{onnx_path}: {done} convolutions loaded of {n_conv}"
    print(f"initialised {done} convolutions from {onnx_path}")


def freeze_bn_stats(model):
    """Fine-tuning from folded weights: BatchNorm keeps its (identity) statistics."""
    for x in model.modules():
        if isinstance(x, nn.BatchNorm2d):
            x.eval()


def set_seed(seed):
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def train(args):
    _init_torch()
    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    P = dict(PRESETS[args.version])
    if args.epochs:
        P["epochs"] = args.epochs
    seed = P["seed"] if args.seed is None else args.seed
    set_seed(seed)
    ds = CachedSet(args.train_cache)
    model = build_model(P["widths"], P["neck"], P["head"], P["depth"])
    if args.init_onnx:
        load_onnx_weights(model, args.init_onnx)
    nparam = sum(p.numel() for p in model.parameters())
    print(f"{args.version}: {nparam / 1e6:.3f} M parameters, {len(ds)} training images, preset {P}")
    decay, no_decay = [], []
    for n_, p in model.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": 5e-4 * 64},
                             {"params": no_decay, "weight_decay": 0.0}], lr=P["lr"], betas=(0.9, 0.999))
    ema = EMA(model)
    bs = P["batch"]
    steps_per_epoch = len(ds) // bs
    total = args.steps or steps_per_epoch * P["epochs"]
    warm = min(300, total // 10)

    def lr_at(step):
        if step < warm:
            return P["lr"] * (0.1 + 0.9 * step / warm)
        t = (step - warm) / max(1, total - warm)
        return P["lr"] * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * t)))

    os.makedirs(args.out, exist_ok=True)
    ck_path = os.path.join(args.out, "last.pt")
    step, elapsed = 0, 0.0
    log = []
    if os.path.exists(ck_path) and not args.fresh:
        ck = torch.load(ck_path, map_location="cpu", weights_only=False)
        model.load_state_dict(ck["model"])
        ema.ema.load_state_dict(ck["ema"])
        ema.updates = ck["ema_updates"]
        opt.load_state_dict(ck["opt"])
        step, elapsed, log = ck["step"], ck["elapsed"], ck.get("log", [])
        print(f"resumed from {ck_path} at step {step}/{total}")

    def save():
        tmp = ck_path + ".tmp"
        torch.save({"model": model.state_dict(), "ema": ema.ema.state_dict(), "ema_updates": ema.updates,
                    "opt": opt.state_dict(), "step": step, "elapsed": elapsed, "preset": P,
                    "version": args.version, "seed": seed, "log": log,
                    "train_cache": args.train_cache, "n_train": len(ds), "init_onnx": args.init_onnx}, tmp)
        os.replace(tmp, ck_path)

    model.train()
    if args.init_onnx:
        freeze_bn_stats(model)
    t_last_save = time.time()
    t_seg = time.time()
    run_l = None
    while step < total:
        epoch = step // steps_per_epoch
        # the permutation of an epoch depends only on (seed, epoch): resuming is exact in order
        perm = np.random.default_rng(seed * 1000 + epoch).permutation(len(ds))
        aug_rng = np.random.default_rng(seed * 1000003 + step)
        for it in range(step % steps_per_epoch, steps_per_epoch):
            idx = perm[it * bs:(it + 1) * bs].tolist()
            x, gt, mask = make_batch(ds, idx, aug_rng)
            for g in opt.param_groups:
                g["lr"] = lr_at(step)
            boxes, logits = model(x)
            loss, lb, lc, npos = compute_loss(model, boxes, logits, gt, mask)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()
            ema.update(model)
            step += 1
            cur = np.array([loss.item(), lb.item(), lc.item()])
            run_l = cur if run_l is None else 0.95 * run_l + 0.05 * cur
            now = time.time()
            if step % 25 == 0:
                el = elapsed + now - t_seg
                print(f"ep {epoch + 1} step {step}/{total} loss {run_l[0]:.3f} "
                      f"box {run_l[1]:.3f} cls {run_l[2]:.3f} pos {npos} lr {lr_at(step):.2e} "
                      f"{el:.0f}s ({el / step:.2f}s/step)", flush=True)
            if now - t_last_save > args.save_every:
                elapsed += now - t_seg
                t_seg = now
                save()
                t_last_save = now
            if step >= total:
                break
        elapsed += time.time() - t_seg
        t_seg = time.time()
        log.append({"epoch": epoch + 1, "step": step, "loss": float(run_l[0]), "elapsed_s": round(elapsed, 1)})
        save()
        t_last_save = time.time()
        print(f"epoch {epoch + 1} done, {elapsed:.0f}s", flush=True)
    print(f"training finished: {step} steps, {elapsed:.0f}s wall")


# --------------------------------------------------------------------------------------
# Export
# --------------------------------------------------------------------------------------

def load_checkpoint_model(ck_path, use_ema=True):
    _init_torch()
    ck = torch.load(ck_path, map_location="cpu", weights_only=False)
    P = ck["preset"]
    model = build_model(P["widths"], P["neck"], P["head"], P["depth"])
    model.load_state_dict(ck["ema"] if use_ema else ck["model"])
    model.eval()
    return model, ck


def export(args):
    _init_torch()
    torch.set_num_threads(args.threads)
    model, ck = load_checkpoint_model(args.checkpoint)
    model.export_mode = True
    model.anchors(IN_H, IN_W, torch.device("cpu"))   # computed before tracing: constants in the graph
    dummy = torch.zeros(1, 3, IN_H, IN_W)
    os.makedirs(os.path.dirname(os.path.abspath(args.onnx)), exist_ok=True)
    torch.onnx.export(model, dummy, args.onnx, opset_version=17, input_names=["images"],
                      output_names=["output0"], dynamo=False, do_constant_folding=True)
    import onnx
    m = onnx.load(args.onnx)
    onnx.checker.check_model(m)
    # strip doc strings / producer noise that could vary; keep the graph
    print(f"exported {args.onnx}: {os.path.getsize(args.onnx) / 1e6:.2f} MB, opset "
          f"{[o.version for o in m.opset_import]}")
    diff = verify(model, args.onnx, args.sample_cache)
    print(f"onnxruntime vs PyTorch max abs diff: {diff:.3e}")
    return diff


def verify(model, onnx_path, sample_cache=None, n=4):
    """Max abs difference between PyTorch and onnxruntime outputs on sample images."""
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    i, o = sess.get_inputs()[0], sess.get_outputs()[0]
    print(f"  ORT input {i.name} {i.shape} {i.type}; output {o.name} {o.shape} {o.type}")
    if sample_cache:
        ds = CachedSet(sample_cache)
        xs = [make_batch(ds, [j], None)[0] for j in range(0, len(ds), max(1, len(ds) // n))[:n]]
    else:
        g = torch.Generator().manual_seed(0)
        xs = [torch.rand(1, 3, IN_H, IN_W, generator=g) for _ in range(n)]
    worst, wbox, wsc = 0.0, 0.0, 0.0
    model.export_mode = True
    with torch.no_grad():
        for x in xs:
            ref = model(x).numpy()
            got = sess.run(["output0"], {"images": x.numpy()})[0]
            assert got.shape == ref.shape == (1, 4 + NC, anchor_count()), (got.shape, ref.shape)
            d = np.abs(ref - got)
            worst = max(worst, float(d.max()))
            wbox = max(wbox, float(d[:, :4].max()))
            wsc = max(wsc, float(d[:, 4:].max()))
    print(f"  {len(xs)} frames: max abs diff boxes (input px) {wbox:.3e}, scores {wsc:.3e}")
    return worst


def anchor_count():
    return sum((IN_H // s) * (IN_W // s) for s in STRIDES)


# --------------------------------------------------------------------------------------
# Random site layouts (extra training data for v2)
# --------------------------------------------------------------------------------------

def random_scenario(seed: int) -> str:
    """A scenario TOML with the busy-site classes at random positions and headings, seen by
    a UAV at a random height, heading and tilt. Positions are drawn inside the camera's
    ground footprint (camera-relative, then rotated into the world)."""
    r = random.Random(seed)
    h = r.uniform(30.0, 46.0)
    tilt = r.uniform(24.0, 36.0)
    hfov = r.uniform(60.0, 74.0)
    yaw = r.uniform(0.0, 360.0)
    cy, sy = math.cos(math.radians(yaw)), math.sin(math.radians(yaw))
    cam = (r.uniform(-8, 8), r.uniform(-8, 8))
    vfov_half = math.degrees(math.atan(math.tan(math.radians(hfov / 2)) * 720 / 1280))
    near = h * math.tan(math.radians(max(tilt - vfov_half, 0.0))) + 3.0
    far = h * math.tan(math.radians(tilt + vfov_half)) - 6.0

    def spot(margin=0.0):
        f = r.uniform(near + margin, far - margin)
        # lateral half-width of the footprint at forward distance f (slant range ~ sqrt(h^2+f^2))
        half = 0.8 * math.hypot(h, f) * math.tan(math.radians(hfov / 2)) - margin
        l = r.uniform(-half, half)
        return (round(cam[0] + f * cy - l * sy, 2), round(cam[1] + f * sy + l * cy, 2))

    def path(n, margin=0.0):
        return "[" + ", ".join(f"[{x}, {y}]" for x, y in (spot(margin) for _ in range(n))) + "]"

    out = [f'[scenario]\nname = "random-site"\ndescription = "Random layout {seed}"\nduration_s = 30.0\nfps = 10.0\n',
           f'[ground]\nextent_m = [-90.0, -90.0, 90.0, 90.0]\ntexture = "gravel"\ntyre_tracks = {r.randint(1, 6)}\n',
           f'[reference]\ncenter_m = [{spot(4)[0]}, {spot(4)[1]}]\nyaw_deg = {r.uniform(-45, 45):.1f}\nwidth_m = 2.89\nsoiled = 0.2\n',
           f'[camera]\nname = "uav1"\nkind = "uav"\nhfov_deg = {hfov:.1f}\nposition_m = [{cam[0]:.2f}, {cam[1]:.2f}, {h:.1f}]\n'
           f'yaw_deg = {yaw:.1f}\ntilt_deg = {tilt:.1f}\ndrift_m_s = [{r.uniform(-0.15, 0.15):.2f}, {r.uniform(-0.15, 0.15):.2f}, 0.0]\n'
           f'yaw_rate_deg_s = {r.uniform(-0.5, 0.5):.2f}\nwobble_m = 0.5\nwobble_deg = 1.0\n',
           f'[effects]\nocclusion = {r.uniform(0.05, 0.2):.2f}\nillumination = {r.uniform(0.05, 0.2):.2f}\n']
    ent = []
    eid = 1
    ent.append(f'id = {eid}\nclass = "excavator"\npath_m = [[{spot(6)[0]}, {spot(6)[1]}]]\nheading_deg = {r.uniform(0, 360):.1f}\nslew_deg_s = {r.uniform(10, 35):.1f}')
    for cls, sp in (("wheel loader", 2.5), ("truck", 3.5)):
        for _ in range(r.randint(1, 2)):
            eid += 1
            ent.append(f'id = {eid}\nclass = "{cls}"\npath_m = {path(r.randint(2, 4), 4)}\nspeed_m_s = {r.uniform(1.0, sp):.2f}')
    eid += 1
    ent.append(f'id = {eid}\nclass = "robot"\npath_m = {path(2, 2)}\nspeed_m_s = {r.uniform(0.3, 0.8):.2f}')
    actions = ["walk", "walk", "stand", "bend", "reach", "lift", "mocap:131_01", "mocap:131_02", "mocap:131_03"]
    for _ in range(r.randint(5, 9)):
        eid += 1
        a = r.choice(actions)
        if a in ("walk",) or a.startswith("mocap"):
            ent.append(f'id = {eid}\nclass = "worker"\npath_m = {path(r.randint(2, 3), 1)}\nspeed_m_s = {r.uniform(0.8, 2.0):.2f}\naction = "{a}"')
        else:
            p = spot(1)
            ent.append(f'id = {eid}\nclass = "worker"\npath_m = [[{p[0]}, {p[1]}]]\nheading_deg = {r.uniform(0, 360):.1f}\naction = "{a}"')
    out += ["[[entities]]\n" + e + "\n" for e in ent]
    return "\n".join(out)


def write_scenarios(args):
    os.makedirs(args.out, exist_ok=True)
    for s in args.seeds:
        p = os.path.join(args.out, f"random-site-{s}.toml")
        with open(p, "w") as f:
            f.write(random_scenario(s))
        print(p)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("cache", help="letterbox a YOLO export into a uint8 cache")
    c.add_argument("--dirs", nargs="+", required=True, help="export directories (sitecap --export-yolo)")
    c.add_argument("--splits", nargs="+", default=["train"], help="train and/or val")
    c.add_argument("--out", required=True, help="output prefix (writes PREFIX.npy, PREFIX.json)")
    c.add_argument("--every", type=int, default=1, help="keep every N-th frame of each directory")
    t = sub.add_parser("train")
    t.add_argument("--version", choices=sorted(PRESETS), required=True)
    t.add_argument("--train-cache", required=True, nargs="+", help="one or more cache prefixes")
    t.add_argument("--out", required=True, help="checkpoint directory (last.pt; resumes if present)")
    t.add_argument("--epochs", type=int, default=0, help="override the preset's epochs")
    t.add_argument("--seed", type=int, default=None)
    t.add_argument("--threads", type=int, default=1)
    t.add_argument("--save-every", type=float, default=180.0, help="seconds between checkpoints")
    t.add_argument("--fresh", action="store_true", help="ignore an existing checkpoint")
    t.add_argument("--init-onnx", default=None, help="fine-tune: start from this export's weights (same preset network)")
    t.add_argument("--steps", type=int, default=0, help="override the number of steps")
    e = sub.add_parser("export")
    e.add_argument("--checkpoint", required=True)
    e.add_argument("--onnx", required=True)
    e.add_argument("--sample-cache", default=None, help="cache to take verification frames from")
    e.add_argument("--threads", type=int, default=1)
    g = sub.add_parser("scenarios", help="write random-layout scenario files (extra training data)")
    g.add_argument("--seeds", type=int, nargs="+", required=True)
    g.add_argument("--out", required=True)
    a = ap.parse_args()
    if a.cmd == "scenarios":
        write_scenarios(a)
    elif a.cmd == "cache":
        build_cache(a.dirs, a.splits, a.out, a.every)
    elif a.cmd == "train":
        train(a)
    elif a.cmd == "export":
        export(a)


if __name__ == "__main__":
    main()
