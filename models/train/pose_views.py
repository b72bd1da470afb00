#!/usr/bin/env python3
"""2D->3D pose lifter `pose@v3`: pose@v1's network and input contract (17 Human3.6M
keypoints of the last 27 frames, normalized as pose.py's docstring says), fine-tuned from
pose@v1's shipped weights on pose.py's fixed cameras PLUS high oblique masts and UAV
cameras, the views the roadmap's sessions use (busy-site's and approach-uav's UAV 38 m up,
approach-cctv's mast 9 m up). Runs by hand, never in CI:

  1. generate   pose.py's fixed-camera scenarios (train 1-80, held-out 101-112) and two new
                view families, same workers and actions, one camera each:
                  mast: a cctv camera 7-15 m up, 45-70 degrees from straight down, hfov 60-90;
                  uav:  a uav camera 25-50 m up, 20-45 degrees from straight down, hfov 55-80;
                train seeds 201-240 (mast) and 401-440 (uav), held-out 301-306 and 501-506
                (with the hop clip 131_03, never in training);
  2. train      from models/pose/v1/model.onnx (its BatchNorm is folded into the convolutions
                by the export, so each BatchNorm starts as the identity plus the folded bias
                and keeps frozen statistics: an exact start from v1), on all training seeds,
                v1's noise and flip augmentation, a fixed number of steps, seeded;
  3. export     ONNX (opset 17), onnxruntime checked against PyTorch;
  4. evaluate   onnxruntime on every held-out seed, MPJPE / P-MPJPE by `sitecap metrics pose`,
                per view family, from true keypoints and with 2% noise; writes the card.

  python models/train/pose_views.py all --work /tmp/pose3 --out models/pose/v3

SITECAP=path/to/sitecap picks the binary (default: pose.py's).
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

import pose as P
import scenes

# view family -> (train seeds, held-out seeds)
VIEWS = {"fixed": (P.TRAIN_SEEDS, P.TEST_SEEDS),
         "mast": (list(range(201, 241)), list(range(301, 307))),
         "uav": (list(range(401, 441)), list(range(501, 507)))}
# kind, height m, degrees from straight down, hfov degrees, farthest ground point seen (m)
GEOMETRY = {"mast": ("cctv", (7.0, 15.0), (45.0, 70.0), (60.0, 90.0), 90.0),
            "uav": ("uav", (25.0, 50.0), (20.0, 45.0), (55.0, 80.0), 160.0)}


def view_of(seed):
    for v, (tr, te) in VIEWS.items():
        if seed in tr or seed in te:
            return v
    sys.exit(f"pose_views.py: seed {seed} belongs to no view family")


def train_seeds():
    return [s for tr, _ in VIEWS.values() for s in tr]


def test_seeds():
    return [s for _, te in VIEWS.values() for s in te]


def camera_ok(h, yaw, tilt, hfov, reach):
    cam = P.Cam((0.0, 0.0, h), yaw, tilt, hfov)
    for u, v in [(0, 0), (P.WIDTH, 0), (P.WIDTH, P.HEIGHT), (0, P.HEIGHT), (P.WIDTH / 2, 0)]:
        g = cam.ray_to_ground(u, v)
        if g is None or math.hypot(*g) > reach:
            return False
    return True


def scenario(seed, held_out):
    """pose.py's scenario for a fixed-camera seed; for a mast or uav seed the same workers
    and actions under that family's camera (module docstring)."""
    view = view_of(seed)
    if view == "fixed":
        return P.scenario(seed, held_out)
    kind, hr, tr, fr, reach = GEOMETRY[view]
    rng = random.Random(2_000_003 * seed + 29)
    actions = P.TEST_ACTIONS if held_out else P.TRAIN_ACTIONS
    while True:
        h, tilt, hfov = rng.uniform(*hr), rng.uniform(*tr), rng.uniform(*fr)
        yaw = rng.uniform(-180.0, 180.0)
        if camera_ok(h, yaw, tilt, hfov, reach):
            break
    cam = P.Cam((0.0, 0.0, h), yaw, tilt, hfov)

    def visible_point():
        for _ in range(200):
            g = cam.ray_to_ground(rng.uniform(0.05, 0.95) * P.WIDTH, rng.uniform(0.05, 0.95) * P.HEIGHT)
            if g is not None and cam.sees_person_at(*g):
                return g
        return None

    ents = []
    for eid in range(1, rng.randint(10, 16) + 1):
        names, weights = zip(*actions)
        action = rng.choices(names, weights)[0]
        moving = action == "walk" or (action.startswith("mocap:") and rng.random() < 0.7)
        pts = [p for p in (visible_point() for _ in range(rng.randint(2, 6) if moving else 1)) if p is not None]
        if not pts:
            continue
        start = rng.uniform(0.0, P.DURATION_S - 10.0)
        e = {"id": eid, "class": "worker", "path_m": pts, "action": action,
             "start_s": start, "end_s": min(P.DURATION_S, start + rng.uniform(10.0, 30.0))}
        if len(pts) > 1:
            e["speed_m_s"] = rng.uniform(0.6, 1.6)
            length = sum(math.dist(a, b) for a, b in zip(pts, pts[1:]))
            e["end_s"] = min(e["end_s"], start + length / e["speed_m_s"])
            if e["end_s"] - start < 3.0:
                continue
        else:
            e["heading_deg"] = rng.uniform(-180.0, 180.0)
        ents.append(e)
    out = [scenes.fixed_camera_header(f"pose-{view}-{seed}", f"Random {view} pose scenario (pose lifter {'validation' if held_out else 'training'})",
                                      P.DURATION_S, P.FPS, (P.WIDTH, P.HEIGHT), ents, (kind, hfov, h, yaw, tilt))]
    for e in ents:
        out.extend(scenes.entity_lines(e))
    return "\n".join(out)


def generate(work, seeds):
    os.makedirs(work, exist_ok=True)
    started = time.time()
    for seed in seeds:
        npz = os.path.join(work, f"poses-{seed}.npz")
        if os.path.exists(npz):
            continue
        held_out = seed in test_seeds()
        scen = os.path.join(work, f"pose-{seed}.toml")
        open(scen, "w").write(scenario(seed, held_out))
        sim = os.path.join(work, f"sim-{seed}")
        res = json.loads(subprocess.run([P.SITECAP, "simulate", "--scenario", scen, "--seed", str(seed),
                                         "--out", sim, "--json", "--skip-existing"],
                                        check=True, capture_output=True, text=True).stdout.splitlines()[0])
        tracks = P.read_poses(res["annotations"])
        arrays = {}
        for tid, (fr, kp, j3, act) in sorted(tracks.items()):
            arrays[f"t{tid}_frames"] = np.array(fr, np.int64)
            arrays[f"t{tid}_kp"] = np.array(kp, np.float64)
            arrays[f"t{tid}_j3d"] = np.array(j3, np.float64)
            arrays[f"t{tid}_action"] = np.array(act)
        np.savez_compressed(npz, **arrays)
        for p in glob.glob(os.path.join(sim, "*.mcap")):
            os.remove(p)
        print(f"simulated {view_of(seed)} scenario {seed}: {len(tracks)} tracks, {time.time() - started:.0f} s so far",
              file=sys.stderr)


def init_from_onnx(net, onnx_path):
    """Loads an exported lifter (BatchNorm folded into its convolutions) into build_net():
    each convolution takes the folded weight, its BatchNorm becomes the identity plus the
    folded bias (mean 0, variance 1 - eps, scale 1). Exact in eval mode."""
    import onnx
    import torch
    from onnx import numpy_helper
    m = onnx.load(onnx_path)
    init = {i.name: numpy_helper.to_array(i) for i in m.graph.initializer}
    convs = [n for n in m.graph.node if n.op_type == "Conv"]
    pairs = [(net.expand, net.bn)] + [x for b in net.blocks for x in ((b.conv, b.bn), (b.fc, b.bn2))]
    assert len(convs) == len(pairs) + 1, (len(convs), len(pairs))
    with torch.no_grad():
        for node, (conv, bn) in zip(convs, pairs):
            conv.weight.copy_(torch.from_numpy(init[node.input[1]]))
            bn.bias.copy_(torch.from_numpy(init[node.input[2]]))
            bn.weight.fill_(1.0)
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        last = convs[-1]
        net.shrink.weight.copy_(torch.from_numpy(init[last.input[1]]))
        net.shrink.bias.copy_(torch.from_numpy(init[last.input[2]]))


def frozen_bn(net):
    """Training mode with the BatchNorm statistics kept (dropout on, statistics frozen)."""
    from torch import nn
    net.train()
    for mod in net.modules():
        if isinstance(mod, nn.BatchNorm1d):
            mod.eval()


def train(work, out_ckpt, init, steps, lr, seed, minutes, batch=1024):
    import torch
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(seed)
    data, test = P.load(work, train_seeds()), P.load(work, test_seeds())
    assert not (set(data["action"]) & {P.HELD_OUT_CLIP})
    n = len(data["kp"])
    print(f"training frames {n}, held-out frames {len(test['kp'])}", file=sys.stderr)
    net = P.build_net()
    init_from_onnx(net, init)
    params = sum(p.numel() for p in net.parameters())
    opt = torch.optim.Adam(net.parameters(), lr=lr, amsgrad=True)
    flip = torch.tensor(P.FLIP)
    kp_all, j3_all, win_all = data["kp"], data["j3d"], data["win"]
    h_all = P.heights(kp_all)
    tidx = np.linspace(0, len(test["kp"]) - 1, 4000).astype(np.int64)
    tx, ty = torch.tensor(P.inputs(test, tidx)), torch.tensor(P.targets(test, tidx))

    def heldout():
        net.eval()
        with torch.no_grad():
            return 1000 * (net(tx) - ty).norm(dim=-1).mean().item()

    log = [{"step": 0, "heldout_sample_mpjpe_mm": heldout(), "wall_s": 0.0}]
    print(json.dumps(log[-1]), file=sys.stderr)
    started, total, count, done = time.time(), 0.0, 0, 0
    for step in range(steps):
        if time.time() - started > 60 * minutes:
            break
        frozen_bn(net)
        # lr decays exponentially to 3% of its start over the planned steps
        for g in opt.param_groups:
            g["lr"] = lr * 0.03 ** (step / max(steps - 1, 1))
        idx = rng.integers(0, n, batch)
        win = kp_all[win_all[idx]]
        sigma = rng.uniform(0.0, 0.04, size=batch).astype(np.float32) * h_all[idx]
        win = win + rng.standard_normal(win.shape).astype(np.float32) * sigma[:, None, None, None]
        x = torch.from_numpy(P.normalize(win).astype(np.float32))
        j = j3_all[idx]
        y = torch.from_numpy((j - j[:, 0:1]).astype(np.float32))
        fl = torch.from_numpy(rng.random(batch) < 0.5)
        x = torch.where(fl[:, None, None, None], x[:, :, flip] * torch.tensor([-1.0, 1.0]), x)
        y = torch.where(fl[:, None, None], y[:, flip] * torch.tensor([-1.0, 1.0, 1.0]), y)
        loss = (net(x) - y).norm(dim=-1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        total, count, done = total + loss.item(), count + 1, step + 1
        if done % 100 == 0 or done == steps:
            log.append({"step": done, "train_mpjpe_mm": 1000 * total / count, "heldout_sample_mpjpe_mm": heldout(),
                        "wall_s": time.time() - started})
            total, count = 0.0, 0
            print(json.dumps(log[-1]), file=sys.stderr)
            torch.save({"state": net.state_dict(), "steps": done, "planned_steps": steps, "lr": lr, "seed": seed,
                        "batch": batch, "wall_s": time.time() - started, "params": params, "train_frames": n,
                        "log": log, "init": init, "train_sequences": int(len(set(data["seq"])))}, out_ckpt)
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
    test = P.load(work, test_seeds())
    x = P.inputs(test, np.linspace(0, len(test["kp"]) - 1, 256).astype(np.int64))
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    with torch.no_grad():
        ref = net(torch.tensor(x)).numpy()
    diff = float(np.abs(sess.run(None, {"keypoints": x})[0] - ref).max())
    assert diff < 1e-4, diff
    zero = sess.run(None, {"keypoints": np.zeros((3, P.WINDOW, 17, 2), np.float32)})[0]
    assert np.isfinite(zero).all() and (zero[:, 0] == 0).all()
    return diff


def scores(onnx_path, work):
    """Per view family and overall: MPJPE / P-MPJPE from true keypoints and with 2% noise."""
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    tmp = os.path.join(work, "eval-views", os.path.basename(os.path.dirname(onnx_path)))
    os.makedirs(tmp, exist_ok=True)
    out = {}
    for view, (_, te) in list(VIEWS.items()) + [("all", (None, test_seeds()))]:
        d = P.load(work, te)
        idx = np.arange(len(d["kp"]))

        def predict(x):
            return np.concatenate([sess.run(None, {"keypoints": x[b:b + 4096]})[0] for b in range(0, len(x), 4096)])

        gt = P.targets(d, idx)
        r = P.sitecap_pose(gt, predict(P.inputs(d, idx)), tmp, f"{view}-true")
        r["mpjpe_noisy_2d_mm"] = P.sitecap_pose(gt, predict(P.inputs(d, idx, noise=0.02, seed=7)), tmp, f"{view}-noisy")["mpjpe_mm"]
        r["sequences"] = int(len(set(d["seq"])))
        out[view] = r
    return out


def evaluate(onnx_path, ckpt_path, work, card_path, diff, baseline):
    import torch
    ck = torch.load(ckpt_path, weights_only=False)
    res = {"v3": scores(onnx_path, work), "baseline": scores(baseline, work)}
    json.dump(res, open(os.path.join(work, "evaluation-views.json"), "w"), indent=1)
    write_card(onnx_path, card_path, ck, res, diff)
    print(json.dumps(res, indent=1))


def write_card(onnx_path, card_path, ck, res, diff):
    sha = hashlib.sha256(open(onnx_path, "rb").read()).hexdigest()
    v, b = res["v3"], res["baseline"]
    seeds = {k: tr for k, (tr, _) in VIEWS.items()}
    held = {k: te for k, (_, te) in VIEWS.items()}
    lines = [f'''name = "pose"
version = "v3"
sha256 = "{sha}"
task = "pose"
description = "sitecap reference 2D-to-3D pose lifter v3: pose@v1's causal temporal convolutional network and input contract (17 Human3.6M keypoints of the last {P.WINDOW} frames in, the last frame's 17 joints out, metres, root-relative, camera axes; {ck['params'] / 1e6:.2f} M parameters), fine-tuned from pose@v1 on fixed cameras plus high oblique masts and UAV cameras (the views of busy-site, approach-uav and approach-cctv)"
trained_by = "models/train/pose_views.py"
size_bytes = {os.path.getsize(onnx_path)}
opset = 17

[input]
name = "keypoints"
shape = [-1, {P.WINDOW}, 17, 2]
dtype = "float32"
layout = "h36m-2d-normalized"    # [batch, frame (oldest first), joint, (x, y)]
keypoints = "h36m17"

[output]
name = "joints"
shape = [-1, 17, 3]
dtype = "float32"
layout = "h36m-3d-root-relative-camera"   # metres; pelvis exactly [0, 0, 0]; x right, y down, z forward

[contract]
receptive_field = {P.WINDOW}
causal = true                    # the output is the LAST frame of the window
fps = {P.FPS}
normalization = {json.dumps(P.NORMALIZATION)}
joints = {json.dumps(P.JOINTS)}
flip_pairs = [[1, 4], [2, 5], [3, 6], [11, 14], [12, 15], [13, 16]]

[training]
data = "pose@v1's random fixed-camera scenarios (models/train/pose.py: cctv or cobot 2-6 m up) plus the same workers and actions under a mast (cctv 7-15 m up, 45-70 degrees from straight down, hfov 60-90) or a UAV (25-50 m up, 20-45 degrees from straight down, hfov 55-80) camera, random heading (models/train/pose_views.py generate); 320x180, ground-truth 2D keypoints and camera-frame joints at 10 frames/s, frames with all 17 keypoints inside the image"
views = ["fixed", "mast", "uav"]
seeds_fixed = {json.dumps(seeds["fixed"])}
seeds_mast = {json.dumps(seeds["mast"])}
seeds_uav = {json.dumps(seeds["uav"])}
sequences = {ck['train_sequences']}
frames = {ck['train_frames']}
fine_tuned_from = "pose@v1 (models/pose/v1/model.onnx; its folded BatchNorm kept as a frozen per-channel affine)"
steps = {ck['steps']}    # of {ck['planned_steps']} planned
batch = {ck['batch']}
seed = {ck['seed']}
optimizer = "Adam (amsgrad) lr {ck['lr']:g} decayed exponentially to 3% over the planned steps, loss MPJPE, dropout 0.25, batches drawn uniformly from all training frames"
augmentation = "pose@v1's: Gaussian keypoint noise, sigma uniform in [0, 4%] of the person's 2D height, every frame; horizontal flip of half of each batch"
wall_time_s = {ck['wall_s']:.0f}
hardware = "this 2-core machine (shared with two other trainings), CPU, 1 thread, nice 10"

[validation]
held_out = "seeds fixed {held['fixed'][0]}-{held['fixed'][-1]} (pose@v1's held-out set), mast {held['mast'][0]}-{held['mast'][-1]}, uav {held['uav'][0]}-{held['uav'][-1]}, never trained on, with the hop clip mocap:131_03 (never in training); onnxruntime on the exported model; MPJPE and P-MPJPE by sitecap metrics pose; noisy = Gaussian keypoint noise sigma 2% of the person's height"
sequences = {v['all']['sequences']}
frames = {v['all']['frames']}
mpjpe_mm = {v['all']['mpjpe_mm']:.2f}
p_mpjpe_mm = {v['all']['p_mpjpe_mm']:.2f}
mpjpe_noisy_2d_mm = {v['all']['mpjpe_noisy_2d_mm']:.2f}
pose_v1_mpjpe_mm = {b['all']['mpjpe_mm']:.2f}    # the same frames through pose@v1
onnxruntime_vs_torch_max_abs_m = {diff:.1e}

[validation.per_view]''']
    for k in VIEWS:
        r = v[k]
        lines.append(f'"{k}" = {{ frames = {r["frames"]}, mpjpe_mm = {r["mpjpe_mm"]:.2f}, p_mpjpe_mm = {r["p_mpjpe_mm"]:.2f}, '
                     f'mpjpe_noisy_2d_mm = {r["mpjpe_noisy_2d_mm"]:.2f}, pose_v1_mpjpe_mm = {b[k]["mpjpe_mm"]:.2f} }}')
    lines.append("")
    open(card_path, "w").write("\n".join(lines))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["generate", "train", "export", "evaluate", "all"])
    ap.add_argument("--work", default="/tmp/pose3")
    ap.add_argument("--out", default=os.path.join(P.ROOT, "models/pose/v3"))
    ap.add_argument("--init", default=os.path.join(P.ROOT, "models/pose/v1/model.onnx"))
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--minutes", type=float, default=25.0, help="stop training early after this wall time")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    P.SITECAP = os.environ.get("SITECAP", P.SITECAP)
    ckpt = os.path.join(a.work, "run-views", "last.pt")
    os.makedirs(os.path.dirname(ckpt), exist_ok=True)
    onnx_path = os.path.join(a.out, "model.onnx")
    if a.what in ("generate", "all"):
        generate(a.work, train_seeds() + test_seeds())
    if a.what in ("train", "all"):
        train(a.work, ckpt, a.init, a.steps, a.lr, a.seed, a.minutes)
    if a.what in ("export", "all", "evaluate"):
        diff = export(ckpt, onnx_path, a.work)
    if a.what in ("evaluate", "all"):
        evaluate(onnx_path, ckpt, a.work, os.path.join(a.out, "card.toml"), diff, a.init)


if __name__ == "__main__":
    main()
