#!/usr/bin/env python3
"""Reference trajectory predictor (`trajectory@v1`): the generator of a Social GAN
(Gupta et al., CVPR 2018) without pooling (S-GAN's vanilla variant), trained with the variety
loss (best of K = 20), noise as an input so that sitecap seeds it.

Runs by hand, never in CI:

  1. data      windows of 8 observed + 14 future points at 0.4 s: ETH/UCY (the five
               leave-one-out splits eth, hotel, univ, zara1, zara2 as in Social GAN; the
               held-out scene's whole file is its test set) and simulated construction-site
               motion (random scenarios written by `scenario()`, seeds 1-16 to train and 91-92
               to check, rendered by `sitecap simulate`; the world positions of
               /gt/<camera>/objects every 4th frame). Not the shipped busy-site / patterns
               scenarios: their motion does not depend on the seed, so every seed of them has
               the trajectories of the held-out seeds 101-102 (see SIM_SEEDS);
  2. train     one model per leave-one-out split (for the validation table only) and the
               shipped model on all eight files' train parts plus the simulated sessions;
  3. evaluate  each leave-one-out model and the constant-velocity baseline on its held-out
               scene: trajectory CSVs scored by `sitecap metrics traj --json`;
  4. export    the shipped model as ONNX (opset 17, dynamic N and K), checked against PyTorch
               (and for determinism and finite output on still and very fast agents),
               scored on the held-out random scenarios, and its card (`card` rewrites only
               the card).

Everything is seeded (numpy, torch; one thread), so a rerun gives the same models. Training
takes 2-3 minutes a model here (six models, about 15 minutes), the data step about 2 minutes
(18 simulations).

  python models/train/trajectory.py all --work /tmp/trajectory --out models/trajectory/v1

Needs a Python with torch, onnx, onnxruntime, numpy, mcap==1.6.0, mcap-protobuf-support, the
ETH/UCY files in ../shared/data/eth_ucy/trajectron_raw and a built sitecap
(target/release/sitecap, or $CARGO_TARGET_DIR/release/sitecap).

Contract (the card's [input], [noise], [output], [contract]):
  observed  float32 [N, 8, 2]      each agent's 8 last ground positions (0.4 s apart, oldest
                                   first, metres) minus its last one: observed[:, 7] == 0
  noise     float32 [K, N, 8]      standard normal; zeros give the model's central sample
  future    float32 [K, N, 14, 2]  positions 0.4 s .. 5.6 s ahead, minus the last observed one
The graph has no random operator: the same inputs give the same output.
"""
import argparse
import glob
import hashlib
import json
import math
import os
import subprocess
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SITECAP = os.path.join(os.environ.get("CARGO_TARGET_DIR", os.path.join(ROOT, "target")), "release", "sitecap")
ETH_UCY = os.path.join(os.path.dirname(ROOT), "shared", "data", "eth_ucy", "trajectron_raw")
OBS, PRED, PRED_EVAL = 8, 14, 12      # observed points, decoder steps, Social GAN's horizon
STEP_S = 0.4
NOISE_DIM = 8
K_TRAIN = 20
# Social GAN's leave-one-out splits: the test scene(s) of each; every other file trains.
SPLITS = {
    "eth": ["biwi_eth"],
    "hotel": ["biwi_hotel"],
    "univ": ["students001", "students003"],
    "zara1": ["crowds_zara01"],
    "zara2": ["crowds_zara02"],
}
FILES = ["biwi_eth", "biwi_hotel", "crowds_zara01", "crowds_zara02", "crowds_zara03",
         "students001", "students003", "uni_examples"]
# Simulated training sessions: random construction-site scenarios written by `scenarios()`
# (seeds 1-16). Not the shipped busy-site / patterns scenarios: their motion is scripted and the
# same for every seed (the seed changes textures, noise, camera jitter and dust), so training on
# busy-site 1-8 would be training on the held-out busy-site 101-102 and patterns 101
# trajectories. No seed >= 100.
SIM_SEEDS = list(range(1, 17))
SIM_TEST_SEEDS = [91, 92]            # random scenarios for a check of the shipped model only
SIM_FRACTION = 0.25                  # share of simulated windows in each shipped-model batch
SIM_SKIP_CLASSES = {"footing"}       # the reference footing never moves
FRAMES_PER_STEP = 4                  # 10 frames/s in the simulator, 0.4 s a step
# Social GAN's reported numbers (best of 20, 8 observed / 12 predicted, metres; SGAN 20VP-20).
SGAN = {"eth": (0.87, 1.62), "hotel": (0.67, 1.37), "univ": (0.76, 1.52),
        "zara1": (0.35, 0.68), "zara2": (0.42, 0.84), "average": (0.61, 1.21)}

HP = dict(emb=16, enc_h=32, dec_h=32, mlp=64, noise=NOISE_DIM)
TRAIN = dict(steps=3000, batch=128, lr=1e-3, lr_end=1e-4, central_weight=0.5, seed=1)


# ----------------------------------------------------------------------------------- data

def read_eth_ucy(path):
    """`frame agent x y` rows -> {agent: {frame: (x, y)}} and the frame step (10)."""
    a = np.loadtxt(path, dtype=np.float64)
    tracks = {}
    for f, p, x, y in a:
        tracks.setdefault(int(p), {})[int(round(f))] = (x, y)
    return tracks


def windows(tracks, step, need, length):
    """Every window of `length` points at consecutive frames (`step` apart) where the agent
    is present in at least the first `need`; returns (start frame, agent, xy [length, 2],
    mask [length]) tuples. Frames absent after `need` are masked out (their xy is the last
    present one)."""
    out = []
    for agent, pts in tracks.items():
        for f0 in sorted(pts):
            fr = [f0 + i * step for i in range(length)]
            if not all(f in pts for f in fr[:need]):
                continue
            mask = np.zeros(length, np.float32)
            xy = np.zeros((length, 2), np.float64)
            for i, f in enumerate(fr):
                if f in pts and (i < need or mask[i - 1] > 0):
                    xy[i], mask[i] = pts[f], 1.0
                else:
                    xy[i] = xy[i - 1]
            out.append((f0, agent, xy, mask))
    return out


def pack(ws):
    if not ws:
        return dict(xy=np.zeros((0, OBS + PRED, 2), np.float32), mask=np.zeros((0, OBS + PRED), np.float32))
    return dict(xy=np.stack([w[2] for w in ws]).astype(np.float32), mask=np.stack([w[3] for w in ws]))


def test_windows(tracks, step, scene):
    """Social GAN's test windows: 8 + 12 consecutive points, agents present in all 20,
    windows with at least two such agents (its `num_peds_considered > min_ped`, min_ped = 1).
    Returns the scene name of each window ("<scene>/<start frame>"), frames, agents, xy."""
    by_start = {}
    for f0, agent, xy, mask in windows(tracks, step, OBS + PRED_EVAL, OBS + PRED_EVAL):
        by_start.setdefault(f0, []).append((agent, xy))
    rows = []
    for f0 in sorted(by_start):
        if len(by_start[f0]) < 2:
            continue
        for agent, xy in sorted(by_start[f0], key=lambda t: t[0]):
            rows.append((f"{scene}/{f0}", f0, agent, xy))
    return dict(scene=np.array([r[0] for r in rows]), start=np.array([r[1] for r in rows], np.int64),
                agent=np.array([r[2] for r in rows], np.int64), step=step,
                xy=np.stack([r[3] for r in rows]).astype(np.float64))


SCENARIO = """[scenario]
name = "random-trajectories-{seed}"
description = "Random construction-site motion for trajectory training (models/train/trajectory.py)"
duration_s = 60.0
fps = 10.0
width = 800
height = 450

[ground]
extent_m = [-100.0, -70.0, 100.0, 70.0]
texture = "gravel"
tyre_tracks = 2

[camera]
name = "cctv1"
kind = "cctv"
hfov_deg = 90.0
position_m = [0.0, 0.0, 50.0]
yaw_deg = 90.0
tilt_deg = 0.0

[effects]
occlusion = 0.0
"""


def scenario(seed):
    """A random site seen straight down by a fixed camera 50 m up (every entity in view, a
    worker about 4 px wide, so none is dropped as too small; the ground reaches beyond the view,
    where objects leave the ground truth): wheel loaders shuttling between two points (with
    some stops), trucks at 2-6 m/s on long, gently turning roads through the view, slow
    robots, a slewing excavator, workers walking multi-point routes with stops, standing,
    starting at random times. Straight segments at constant speed, as the simulator moves
    entities."""
    import random
    rng = random.Random(seed)
    pt = lambda: (rng.uniform(-36, 36), rng.uniform(-24, 24))
    clamp = lambda p: (max(-38.0, min(38.0, p[0])), max(-26.0, min(26.0, p[1])))

    def route(n, step_lo, step_hi):
        p = [pt()]
        ang = rng.uniform(0, 2 * math.pi)
        for _ in range(n - 1):
            ang += rng.gauss(0, 0.9)
            d = rng.uniform(step_lo, step_hi)
            for _ in range(20):               # turn away from the edge of the site
                q = (p[-1][0] + d * math.cos(ang), p[-1][1] + d * math.sin(ang))
                if abs(q[0]) <= 37 and abs(q[1]) <= 25:
                    break
                ang += rng.uniform(0.5, 2.5)
            p.append(clamp(q))
        return p

    ents = []
    eid = 1
    for _ in range(rng.randint(1, 2)):        # wheel loaders shuttling
        a = pt()
        ang, d = rng.uniform(0, 2 * math.pi), rng.uniform(12, 35)
        b = clamp((a[0] + d * math.cos(ang), a[1] + d * math.sin(ang)))
        ents.append(dict(id=eid, cls="wheel loader", path=[a, b] * 4, speed=rng.uniform(1.0, 4.0),
                         pauses=[(i, rng.uniform(0, 4)) for i in range(8) if rng.random() < 0.3]))
        eid += 1
    for _ in range(rng.randint(2, 3)):        # trucks driving through the view on long, gently turning roads
        r, phi = rng.uniform(55, 90), rng.uniform(0, 2 * math.pi)
        path = [(r * math.cos(phi), 0.7 * r * math.sin(phi))]
        ang = phi + math.pi + rng.gauss(0, 0.3)
        for _ in range(rng.randint(3, 6)):
            d = rng.uniform(30, 60)
            q = (path[-1][0] + d * math.cos(ang), path[-1][1] + d * math.sin(ang))
            if abs(q[0]) > 98 or abs(q[1]) > 68:
                break
            path.append(q)
            ang += rng.gauss(0, 0.35)
        if len(path) < 2:
            continue
        speed, start = rng.uniform(2.0, 6.0), rng.uniform(0, 40)
        length = sum(math.dist(path[i], path[i + 1]) for i in range(len(path) - 1))
        ents.append(dict(id=eid, cls="truck", path=path, speed=speed, start=start, end=start + length / speed))
        eid += 1
    for _ in range(rng.randint(0, 2)):        # robots
        ents.append(dict(id=eid, cls="robot", path=route(rng.randint(2, 5), 2, 8), speed=rng.uniform(0.2, 1.0),
                         pauses=[(1, rng.uniform(0, 5))]))
        eid += 1
    if rng.random() < 0.5:                    # a slewing excavator (stays put)
        ents.append(dict(id=eid, cls="excavator", path=[pt()], heading=rng.uniform(-180, 180), slew=rng.uniform(10, 30)))
        eid += 1
    eid = 10
    for _ in range(rng.randint(5, 10)):       # workers
        kind = rng.random()
        if kind < 0.15:
            w = dict(path=[pt()], action="stand")
        else:
            n = rng.randint(2, 7)
            w = dict(path=route(n, 3, 15), speed=rng.uniform(0.5, 1.9), action="walk",
                     pauses=[(i, rng.uniform(0.5, 6)) for i in range(1, n - 1) if rng.random() < 0.3])
        w.update(id=eid, cls="worker")
        if rng.random() < 0.5:
            w["start"] = rng.uniform(0, 30)
        ents.append(w)
        eid += 1
    out = [SCENARIO.format(seed=seed)]
    for e in ents:
        out.append("[[entities]]")
        out.append(f"id = {e['id']}")
        out.append(f'class = "{e["cls"]}"')
        out.append("path_m = [" + ", ".join(f"[{x:.2f}, {y:.2f}]" for x, y in e["path"]) + "]")
        if "speed" in e:
            out.append(f"speed_m_s = {e['speed']:.3f}")
        if "start" in e:
            out.append(f"start_s = {e['start']:.2f}")
        if "end" in e:
            out.append(f"end_s = {e['end']:.2f}")
        if e.get("pauses"):
            out.append("pauses = [" + ", ".join(f"[{i}, {d:.2f}]" for i, d in e["pauses"]) + "]")
        if "heading" in e:
            out.append(f"heading_deg = {e['heading']:.1f}")
        if "slew" in e:
            out.append(f"slew_deg_s = {e['slew']:.1f}")
        if "action" in e:
            out.append(f'action = "{e["action"]}"')
        out.append("")
    return "\n".join(out)


def simulate(work, seeds=SIM_SEEDS):
    """Writes the random scenarios and runs `sitecap simulate` on each (skipped when already
    there); returns the annotation layers."""
    layers = []
    os.makedirs(os.path.join(work, "sim"), exist_ok=True)
    for seed in seeds:
        assert seed < 100, "seeds >= 100 are held out"
        d = os.path.join(work, "sim", f"random-{seed}")
        done = os.path.join(d, "files.txt")
        if not os.path.exists(done):
            scen = os.path.join(work, "sim", f"random-trajectories-{seed}.toml")
            open(scen, "w").write(scenario(seed))
            t = time.time()
            out = subprocess.run([SITECAP, "simulate", "--scenario", scen, "--seed", str(seed), "--out", d],
                                 check=True, capture_output=True, text=True).stdout
            open(done, "w").write(out)
            print(f"simulated random-trajectories {seed} in {time.time() - t:.0f} s", file=sys.stderr)
        gt = sorted(glob.glob(os.path.join(d, "*.gt.mcap")))
        assert len(gt) == 1, f"{d}: expected one annotation layer, found {gt}"
        layers.append((f"random-{seed}", gt[0]))
    return layers


def read_sim_tracks(gt_path):
    """World positions of every object (not the footing) per camera frame index:
    {track: {frame index: (x, y)}}, frames numbered in order of their time."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    per_time = {}
    with open(gt_path, "rb") as f:
        r = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, d in r.iter_decoded_messages():
            if not channel.topic.endswith("/objects"):
                continue
            fr = per_time.setdefault((channel.topic, message.log_time), {})
            for o in d.objects:
                if o.has_world_position and o.class_name not in SIM_SKIP_CLASSES and o.track_id != 0:
                    fr[o.track_id] = (o.world_position.x, o.world_position.y)
    topics = sorted({t for t, _ in per_time})
    tracks = {}
    for ti, topic in enumerate(topics):          # one camera per shipped scenario; keep ids apart
        times = sorted(t for tp, t in per_time if tp == topic)
        for i, t in enumerate(times):
            for tid, xy in per_time[(topic, t)].items():
                tracks.setdefault(ti * 100000 + tid, {})[i] = xy
    return tracks


def data(work, sim=True):
    os.makedirs(os.path.join(work, "data"), exist_ok=True)
    t0 = time.time()
    train_w, val_w = {}, {}
    for name in FILES:
        for part, store in (("train", train_w), ("val", val_w)):
            tr = read_eth_ucy(os.path.join(ETH_UCY, part, f"{name}_{part}.txt"))
            store[name] = pack(windows(tr, 10, OBS + PRED_EVAL, OBS + PRED))
    for name in FILES:
        for part, store in (("train", train_w), ("val", val_w)):
            np.savez(os.path.join(work, "data", f"{part}-{name}.npz"), **store[name])
    summary = {}
    for split, tests in SPLITS.items():
        parts = [test_windows(read_eth_ucy(os.path.join(ETH_UCY, "all_data", f"{n}.txt")), 10, n) for n in tests]
        test = {k: (np.concatenate([p[k] for p in parts]) if k != "step" else 10) for k in parts[0]}
        np.savez(os.path.join(work, "data", f"test-{split}.npz"), **test)
        summary[split] = dict(train=int(sum(len(train_w[n]["xy"]) for n in FILES if n not in tests)),
                              val=int(sum(len(val_w[n]["xy"]) for n in FILES if n not in tests)),
                              test_agents=int(len(test["xy"])), test_windows=int(len(set(test["scene"]))))
    sim_counts = {}
    for name, gt in (simulate(work) if sim else []):
        tr = read_sim_tracks(gt)
        # start a window at every frame (4 phases of the 0.4 s grid), points every 4 frames
        ws = windows(tr, FRAMES_PER_STEP, OBS + PRED_EVAL, OBS + PRED)
        np.savez(os.path.join(work, "data", f"sim-{name}.npz"), **pack(ws))
        sim_counts[name] = len(ws)
    if sim:                          # held-out random scenarios (test windows 8 + 12, every start frame)
        parts = [test_windows(read_sim_tracks(gt), FRAMES_PER_STEP, name) for name, gt in simulate(work, SIM_TEST_SEEDS)]
        test = {k: (np.concatenate([p[k] for p in parts]) if k != "step" else FRAMES_PER_STEP) for k in parts[0]}
        np.savez(os.path.join(work, "data", "test-sim.npz"), **test)
        summary["sim_test"] = dict(test_agents=int(len(test["xy"])), test_windows=int(len(set(test["scene"]))))
    summary["all"] = dict(train=int(sum(len(train_w[n]["xy"]) for n in FILES)),
                          val=int(sum(len(val_w[n]["xy"]) for n in FILES)), sim=sim_counts)
    summary["wall_s"] = round(time.time() - t0, 1)
    json.dump(summary, open(os.path.join(work, "data", "summary.json"), "w"), indent=1)
    print(json.dumps(summary, indent=1))


def load_train(work, split):
    """Training and validation windows of a split ("all": every file, plus simulation)."""
    held = SPLITS.get(split, [])
    load = lambda part, n: np.load(os.path.join(work, "data", f"{part}-{n}.npz"))
    tr = [load("train", n) for n in FILES if n not in held]
    va = [load("val", n) for n in FILES if n not in held]
    cat = lambda ds: {k: np.concatenate([d[k] for d in ds]) for k in ("xy", "mask")}
    train, val = cat(tr), cat(va)
    sim = None
    if split == "all":
        paths = sorted(glob.glob(os.path.join(work, "data", "sim-*.npz")))
        if paths:
            sim = cat([np.load(p) for p in paths])
    return train, val, sim


# ---------------------------------------------------------------------------------- model

def make_model():
    import torch
    from torch import nn

    class Cell(nn.Module):
        """An LSTM cell written out (MatMul, Sigmoid, Tanh), so it runs on [K, N, .] tensors
        and exports to plain ONNX operators."""

        def __init__(self, n_in, n_h):
            super().__init__()
            self.ih = nn.Linear(n_in, 4 * n_h)
            self.hh = nn.Linear(n_h, 4 * n_h, bias=False)
            with torch.no_grad():                  # forget gate bias 1
                self.ih.bias[n_h:2 * n_h].fill_(1.0)

        def forward(self, x, h, c):
            i, f, g, o = (self.ih(x) + self.hh(h)).chunk(4, dim=-1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            return torch.sigmoid(o) * torch.tanh(c), c

    class Generator(nn.Module):
        """Social GAN's generator without pooling: a shared spatial embedding of the
        displacements, an LSTM encoder over the 7 observed displacements, an MLP from its
        last hidden state to the decoder's initial hidden state (less the noise dims), the
        noise concatenated, and an LSTM decoder that feeds back its own displacements for
        14 steps. Each decoded displacement is the constant-velocity step (p7 - p0) / 7 plus
        the decoder's correction: the LSTM's output is bounded (tanh), and without this a
        machine faster than most of the training data (2.5 m/s and up) was predicted at half
        its speed; now any speed is carried on and only the correction is learned."""

        def __init__(self, emb, enc_h, dec_h, mlp, noise):
            super().__init__()
            self.enc_h, self.dec_h = enc_h, dec_h
            self.embed = nn.Linear(2, emb)
            self.encoder = Cell(emb, enc_h)
            self.context = nn.Sequential(nn.Linear(enc_h, mlp), nn.ReLU(), nn.Linear(mlp, dec_h - noise))
            self.decoder = Cell(emb, dec_h)
            self.hidden2pos = nn.Linear(dec_h, 2)

        def forward(self, observed, noise):
            disp = observed[:, 1:, :] - observed[:, :-1, :]             # [N, 7, 2]
            zero = torch.zeros_like(observed[:, 0, :1])                 # [N, 1]
            h = zero.expand(-1, self.enc_h)
            c = h
            for t in range(OBS - 1):
                h, c = self.encoder(self.embed(disp[:, t, :]), h, c)
            kzero = torch.zeros_like(noise[:, :, :1])                   # [K, N, 1]
            ctx = self.context(h).unsqueeze(0) + kzero                  # [K, N, dec_h - noise]
            h = torch.cat([ctx, noise], dim=-1)                         # [K, N, dec_h]
            c = torch.zeros_like(h)
            last = disp[:, -1, :].unsqueeze(0) + kzero                  # [K, N, 2]
            pos = torch.zeros_like(last)
            vel = (observed[:, -1, :] - observed[:, 0, :]).unsqueeze(0) / (OBS - 1) + kzero   # [K, N, 2]
            out = []
            for t in range(PRED):
                h, c = self.decoder(self.embed(last), h, c)
                last = vel + self.hidden2pos(h)
                pos = pos + last
                out.append(pos)
            return torch.stack(out, dim=2)                              # [K, N, 14, 2]

    return Generator(**HP)


# ------------------------------------------------------------------------------- training

def rotate(xy, rng):
    """Random rotation about the last observed point (data are already relative to it)."""
    a = rng.uniform(0, 2 * math.pi, size=len(xy))
    c, s = np.cos(a), np.sin(a)
    r = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2).astype(np.float32)   # [B, 2, 2]
    return np.einsum("bij,btj->bti", r, xy)


def relative(xy):
    return xy - xy[:, OBS - 1:OBS, :]


def train(work, split, out_dir, steps=None, log=True):
    """Adam on the variety loss: per agent, the best of K = 20 samples by mean displacement
    over the (masked) 14 future points; plus `central_weight` times the mean displacement of
    the zero-noise sample, so that noise = 0 is a usable single prediction."""
    import torch
    torch.set_num_threads(1)
    hp = dict(TRAIN)
    if steps:
        hp["steps"] = steps
    torch.manual_seed(hp["seed"])
    rng = np.random.default_rng(hp["seed"])
    tr, va, sim = load_train(work, split)
    xy_all, mask_all = relative(tr["xy"]).astype(np.float32), tr["mask"]
    n_sim = 0 if sim is None else len(sim["xy"])
    b_sim = 0 if sim is None else int(round(SIM_FRACTION * hp["batch"]))
    if sim is not None:
        sim_xy, sim_mask = relative(sim["xy"]).astype(np.float32), sim["mask"]
    net = make_model()
    opt = torch.optim.Adam(net.parameters(), lr=hp["lr"])
    gamma = (hp["lr_end"] / hp["lr"]) ** (1.0 / hp["steps"])
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    t0 = time.time()
    hist = []
    for step in range(hp["steps"]):
        idx = rng.integers(0, len(xy_all), hp["batch"] - b_sim)
        xy, mask = xy_all[idx], mask_all[idx, OBS:]
        if b_sim:                                                         # a fixed share of simulated windows
            j = rng.integers(0, n_sim, b_sim)
            xy, mask = np.concatenate([xy, sim_xy[j]]), np.concatenate([mask, sim_mask[j, OBS:]])
        xy, mask = torch.tensor(rotate(xy, rng)), torch.tensor(mask)      # [B, 22, 2], [B, 14]
        z = torch.randn(K_TRAIN, hp["batch"], NOISE_DIM)
        z[0] = 0.0                                                        # sample 0 is the central one
        fut = net(xy[:, :OBS], z)                                          # [K, B, 14, 2]
        d = torch.sqrt(((fut - xy[None, :, OBS:]) ** 2).sum(-1) + 1e-6)   # [K, B, 14]
        ade = (d * mask).sum(-1) / mask.sum(-1)                            # [K, B]
        loss = ade.min(0).values.mean() + hp["central_weight"] * ade[0].mean()
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
        sched.step()
        hist.append(loss.item())
        if log and (step + 1) % 500 == 0:
            print(f"[{split}] step {step + 1} loss {np.mean(hist[-500:]):.4f} {time.time() - t0:.0f} s", file=sys.stderr)
    wall = time.time() - t0
    # validation on the split's val files: best of 20 per agent and zero-noise ADE, 12 steps
    net.eval()
    with torch.no_grad():
        full = va["mask"][:, OBS:OBS + PRED_EVAL].min(1) > 0
        vxy = torch.tensor(relative(va["xy"][full]).astype(np.float32))
        g = torch.Generator().manual_seed(1)
        z = torch.randn(K_TRAIN, len(vxy), NOISE_DIM, generator=g)
        fut = net(vxy[:, :OBS], z)[:, :, :PRED_EVAL]
        d = ((fut - vxy[None, :, OBS:OBS + PRED_EVAL]) ** 2).sum(-1).sqrt().mean(-1)
        z0 = net(vxy[:, :OBS], torch.zeros(1, len(vxy), NOISE_DIM))[:, :, :PRED_EVAL]
        d0 = ((z0 - vxy[None, :, OBS:OBS + PRED_EVAL]) ** 2).sum(-1).sqrt().mean(-1)
    info = dict(split=split, eth_ucy_windows=int(len(xy_all)), sim_windows=int(n_sim), val_windows=int(len(vxy)),
                steps=hp["steps"], batch=hp["batch"], epochs=round(hp["steps"] * (hp["batch"] - b_sim) / len(xy_all), 2), sim_per_batch=b_sim,
                wall_s=round(wall, 1), final_loss=round(float(np.mean(hist[-200:])), 4),
                val_min_ade_agent_20=round(float(d.min(0).values.mean()), 4), val_ade_zero_noise=round(float(d0.mean()), 4),
                params=int(sum(p.numel() for p in net.parameters())))
    os.makedirs(out_dir, exist_ok=True)
    torch.save(net.state_dict(), os.path.join(out_dir, "model.pt"))
    json.dump(info, open(os.path.join(out_dir, "train.json"), "w"), indent=1)
    print(json.dumps(info), file=sys.stderr)
    return info


# ------------------------------------------------------------------------------------ ONNX

def export(ckpt, onnx_path):
    """ONNX opset 17 with dynamic N and K, checked against PyTorch and for determinism and
    finite outputs on still and very fast agents."""
    import torch
    import onnxruntime as ort
    torch.set_num_threads(1)
    net = make_model()
    net.load_state_dict(torch.load(ckpt))
    net.eval()
    os.makedirs(os.path.dirname(onnx_path) or ".", exist_ok=True)
    obs, z = torch.zeros(3, OBS, 2), torch.zeros(2, 3, NOISE_DIM)
    torch.onnx.export(net, (obs, z), onnx_path, input_names=["observed", "noise"], output_names=["future"],
                      dynamic_axes={"observed": {0: "N"}, "noise": {0: "K", 1: "N"}, "future": {0: "K", 1: "N"}},
                      opset_version=17, dynamo=False)
    import onnx
    m = onnx.load(onnx_path)
    onnx.checker.check_model(m)
    ops = sorted({n.op_type for n in m.graph.node})
    assert not any("Random" in o for o in ops), ops
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    rng = np.random.default_rng(7)
    checks = {}
    worst = 0.0
    for n, k in ((1, 1), (5, 20), (37, 3), (200, 20)):
        walk = np.cumsum(rng.normal(0, 0.6, (n, OBS, 2)), 1).astype(np.float32)
        walk -= walk[:, -1:, :]
        noise = rng.standard_normal((k, n, NOISE_DIM)).astype(np.float32)
        a = sess.run(None, {"observed": walk, "noise": noise})[0]
        b = sess.run(None, {"observed": walk, "noise": noise})[0]
        with torch.no_grad():
            t = net(torch.tensor(walk), torch.tensor(noise)).numpy()
        assert a.shape == (k, n, PRED, 2), a.shape
        assert np.array_equal(a, b), "the same noise gave different outputs"
        worst = max(worst, float(np.abs(a - t).max()))
    assert worst < 1e-4, f"onnxruntime and torch differ by {worst}"
    checks["max_abs_diff_vs_torch"] = worst
    stand = sess.run(None, {"observed": np.zeros((4, OBS, 2), np.float32),
                            "noise": rng.standard_normal((20, 4, NOISE_DIM)).astype(np.float32)})[0]
    fast = (np.arange(OBS, dtype=np.float32) - (OBS - 1))[None, :, None] * np.array([30.0, -30.0], np.float32)
    fast = np.repeat(fast, 4, 0)
    fast[1] *= 100.0                                                    # 3 km per step
    fast[2, :, 0] = 0.0
    big = sess.run(None, {"observed": fast, "noise": 10 * rng.standard_normal((20, 4, NOISE_DIM)).astype(np.float32)})[0]
    assert np.isfinite(stand).all() and np.isfinite(big).all(), "non-finite output"
    checks["zero_input_max_m"] = float(np.abs(stand).max())
    checks["zero_input_zero_noise_final_m"] = float(np.abs(sess.run(None, {"observed": np.zeros((1, OBS, 2), np.float32),
                                                                           "noise": np.zeros((1, 1, NOISE_DIM), np.float32)})[0][0, 0, -1]).max())
    checks["fast_input_finite"] = True
    ratios = {}                       # a straight line at constant speed, zero noise: step 12 / (12 x speed)
    for v in (0.2, 0.5, 1.0, 2.0, 4.0, 10.0):
        line = ((np.arange(OBS, dtype=np.float32) - (OBS - 1)) * v)[None, :, None] * np.array([1.0, 0.0], np.float32)
        f = sess.run(None, {"observed": line, "noise": np.zeros((1, 1, NOISE_DIM), np.float32)})[0]
        ratios[f"{v} m/step"] = round(float(f[0, 0, PRED_EVAL - 1, 0] / (PRED_EVAL * v)), 3)
    checks["straight_line_step12_over_cv"] = ratios
    checks["ops"] = ops
    print(json.dumps(checks), file=sys.stderr)
    return checks


# ------------------------------------------------------------------------------ evaluation

def write_csv(path, test, pred_rel):
    """Trajectory CSV for `sitecap metrics traj`: scene (the window), frame, agent, sample,
    x, y. `pred_rel` is [K, A, T, 2] relative to each agent's last observed point, or None
    for the ground truth."""
    last = test["xy"][:, OBS - 1]
    step = int(test["step"])
    T = PRED_EVAL
    frames = test["start"][:, None] + step * np.arange(OBS, OBS + T)[None, :]          # [A, T]
    with open(path, "w") as f:
        if pred_rel is None:
            f.write("scene,frame,agent,x,y\n")
            xy = test["xy"][:, OBS:OBS + T]
            for a in range(len(xy)):
                s, ag = test["scene"][a], test["agent"][a]
                f.write("".join(f"{s},{frames[a, t]},{ag},{xy[a, t, 0]:.5f},{xy[a, t, 1]:.5f}\n" for t in range(T)))
        else:
            f.write("scene,frame,agent,sample,x,y\n")
            absf = pred_rel[:, :, :T].astype(np.float64) + last[None, :, None, :]
            for a in range(absf.shape[1]):
                s, ag = test["scene"][a], test["agent"][a]
                f.write("".join(f"{s},{frames[a, t]},{ag},{k},{absf[k, a, t, 0]:.5f},{absf[k, a, t, 1]:.5f}\n"
                                for k in range(absf.shape[0]) for t in range(T)))


def sitecap_traj(gt, pred):
    out = subprocess.run([SITECAP, "metrics", "traj", "--gt", gt, "--pred", pred, "--json"],
                         check=True, capture_output=True, text=True).stdout
    j = json.loads(out)
    j.pop("per_agent", None)
    return j


def run_onnx(onnx_path, observed, noise, chunk=4096):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    sess = ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])
    outs = []
    for b in range(0, len(observed), chunk):
        outs.append(sess.run(None, {"observed": observed[b:b + chunk], "noise": noise[:, b:b + chunk]})[0])
    return np.concatenate(outs, axis=1)


def evaluate(work, split, onnx_path):
    """The split's held-out windows: the model with K = 20 (noise seeded) and K = 1 (zero
    noise), and the constant-velocity baseline, scored by `sitecap metrics traj`."""
    test = dict(np.load(os.path.join(work, "data", f"test-{split}.npz")))
    d = os.path.join(work, "eval", split)
    os.makedirs(d, exist_ok=True)
    rel = relative(test["xy"])
    observed = rel[:, :OBS].astype(np.float32)
    rng = np.random.default_rng(1000 + (list(SPLITS) + ["sim"]).index(split))
    noise = rng.standard_normal((K_TRAIN, len(observed), NOISE_DIM)).astype(np.float32)
    t0 = time.time()
    f20 = run_onnx(onnx_path, observed, noise)
    f1 = run_onnx(onnx_path, observed, np.zeros((1, len(observed), NOISE_DIM), np.float32))
    infer_s = time.time() - t0
    vel = (rel[:, OBS - 1] - rel[:, 0]) / (OBS - 1)                                       # (p7 - p0) / 7
    cv = (np.arange(1, PRED_EVAL + 1)[None, :, None] * vel[:, None, :])[None]              # [1, A, 12, 2]
    paths = {k: os.path.join(d, f"{k}.csv") for k in ("gt", "model20", "model1", "cv")}
    write_csv(paths["gt"], test, None)
    write_csv(paths["model20"], test, f20)
    write_csv(paths["model1"], test, f1)
    write_csv(paths["cv"], test, cv)
    res = {k: sitecap_traj(paths["gt"], paths[k]) for k in ("model20", "model1", "cv")}
    res["agents"] = int(len(observed))
    res["windows"] = int(len(set(test["scene"])))
    res["inference_s"] = round(infer_s, 2)
    json.dump(res, open(os.path.join(d, "metrics.json"), "w"), indent=1)
    m20, m1, cv_ = res["model20"], res["model1"], res["cv"]
    print(f"[{split}] {res['agents']} agents in {res['windows']} windows: best-of-20 (scene) "
          f"{m20['min_ade_scene']:.3f}/{m20['min_fde_scene']:.3f} (agent {m20['min_ade_agent']:.3f}/{m20['min_fde_agent']:.3f})"
          f"  K=1 {m1['ade']:.3f}/{m1['fde']:.3f}  CV {cv_['ade']:.3f}/{cv_['fde']:.3f}", file=sys.stderr)
    return res


# ----------------------------------------------------------------------------------- card

def r3(v):
    return f"{v:.3f}"


def card_io(central):
    """The card's [input], [noise] and [output] tables: the contract replay's predict stage
    reads, the same for every version of this model (`central`: what the zero-noise sample
    was trained as)."""
    return f'''[input]
name = "observed"
shape = [-1, {OBS}, 2]
dtype = "float32"
layout = "agent-step-xy"        # N agents, 8 ground positions 0.4 s apart, oldest first, metres, minus each agent's last observed position (observed[:, 7] == 0)

[noise]
name = "noise"
shape = [-1, -1, {NOISE_DIM}]
dtype = "float32"
distribution = "standard normal"
layout = "sample-agent-dim"     # K samples x N agents x {NOISE_DIM}; all zeros gives the central sample (trained as {central}, see [training])

[output]
name = "future"
shape = [-1, -1, {PRED}, 2]
dtype = "float32"
layout = "sample-agent-step-xy"  # K x N x 14 positions at 0.4 s .. 5.6 s, metres, relative to each agent's last observed position

'''


def card(work, out):
    onnx_path = os.path.join(out, "model.onnx")
    blob = open(onnx_path, "rb").read()
    info = json.load(open(os.path.join(work, "runs", "all", "train.json")))
    checks = json.load(open(os.path.join(work, "runs", "all", "checks.json")))
    summary = json.load(open(os.path.join(work, "data", "summary.json")))
    ev = {s: json.load(open(os.path.join(work, "eval", s, "metrics.json"))) for s in SPLITS}
    runs = {s: json.load(open(os.path.join(work, "runs", s, "train.json"))) for s in SPLITS}
    rows = {}
    for s in SPLITS:
        e = ev[s]
        rows[s] = [e["model20"]["min_ade_scene"], e["model20"]["min_fde_scene"],
                   e["model20"]["min_ade_agent"], e["model20"]["min_fde_agent"],
                   e["model1"]["ade"], e["model1"]["fde"], e["cv"]["ade"], e["cv"]["fde"]]
    rows["average"] = [float(np.mean([rows[s][i] for s in SPLITS])) for i in range(8)]
    wall_loo = sum(runs[s]["wall_s"] for s in SPLITS)
    lines = [f'''name = "trajectory"
version = "v1"
sha256 = "{hashlib.sha256(blob).hexdigest()}"
task = "predict"
description = "sitecap reference trajectory predictor v1: the generator of a Social GAN without pooling (S-GAN's vanilla variant), an LSTM encoder-decoder (embedding {HP['emb']}, hidden {HP['enc_h']}/{HP['dec_h']}, noise {NOISE_DIM}) whose decoded displacements are corrections to the constant-velocity step, trained with the variety loss (best of {K_TRAIN}); 8 observed points in, K sampled futures of 14 points at 0.4 s out; noise is an input, the graph is deterministic"
trained_by = "models/train/trajectory.py"
size_bytes = {len(blob)}
opset = 17
parameters = {info['params']}

{card_io("a single prediction")}[contract]
step_s = {STEP_S}
observed = {OBS}
predicted = {PRED}
relative = "positions minus the agent's last observed position (observed and future alike); the network encodes the 7 displacements between them and decodes corrections to the constant-velocity step (p7 - p0) / 7"
samples_default = {K_TRAIN}
no_pooling = true               # agents are predicted independently (no social pooling)

[training]
data = "ETH/UCY (the 8 standard files' train parts from trajectron_raw, metres, 0.4 s a point) and simulated construction-site motion: {len(SIM_SEEDS)} random scenarios (models/train/trajectory.py scenario(), seeds {SIM_SEEDS[0]}-{SIM_SEEDS[-1]}, 60 s each: wheel loaders shuttling 12-35 m with some stops, trucks at 2-6 m/s on long, gently turning roads through the view (the ground reaches 100 m out; out of view an object leaves its track), robots, an excavator, workers walking routes with stops or standing) simulated by sitecap simulate; world positions of /gt/<camera>/objects (not the footing) every 4th frame (0.4 s), a window starting at every frame. Not busy-site or patterns: their motion is the same for every seed, so any seed of them would be the held-out seeds' trajectories"
splits = "shipped model: all eight files' train parts + the simulated windows ({SIM_FRACTION:.0%} of every batch); validation table: Social GAN's leave-one-out splits, one model per split trained on the other scenes' train parts only, ETH/UCY only (not shipped)"
windows = "8 + 14 consecutive points with the agent present in the first 20; points 13-14 masked out of the loss where the agent is absent"
sizes = {{ eth_ucy_windows = {info['eth_ucy_windows']}, simulated_windows = {info['sim_windows']}, val_windows = {info['val_windows']} }}
steps = {info['steps']}
batch = {info['batch']}
epochs = {info['epochs']}                  # over the ETH/UCY windows: steps x ETH/UCY windows per batch / windows
optimizer = "Adam lr {TRAIN['lr']} decayed exponentially to {TRAIN['lr_end']}, gradient norm clipped at 1; every window rotated by a random angle about its last observed point"
loss = "variety loss: per agent the best of {K_TRAIN} samples by mean displacement over the future points, + {TRAIN['central_weight']} x the mean displacement of the zero-noise sample (so noise = 0 is a usable single prediction)"
seed = {TRAIN['seed']}
wall_time_s = {info['wall_s']:.0f}              # shipped model; the five leave-one-out models took {wall_loo:.0f} s together
hardware = "this 2-core machine, CPU"
val_min_ade_agent_20 = {info['val_min_ade_agent_20']}     # the eight files' val parts, 12 steps
val_ade_zero_noise = {info['val_ade_zero_noise']}

[validation]
protocol = "Social GAN leave-one-out: train on the other four scenes, test on the held-out scene's whole file; 8 observed, 12 predicted; windows of 20 consecutive frames where an agent is present in all, windows with at least 2 such agents; metrics by sitecap metrics traj --json"
best_of_20 = "min_ade_scene / min_fde_scene: Social GAN's evaluate_model.py (per window, the errors of all its agents summed per sample, the best of 20); noise seeded"
best_of_20_per_agent = "min_ade_agent / min_fde_agent: each agent its own best of 20"
k1 = "one sample with noise = 0 (the mean of the noise)"
constant_velocity = "velocity (p7 - p0) / 7 per step, carried forward"
reference = "Social GAN (SGAN 20VP-20, best of 20, paper): eth 0.87/1.62, hotel 0.67/1.37, univ 0.76/1.52, zara1 0.35/0.68, zara2 0.42/0.84, average 0.61/1.21"
onnx_vs_torch_max_abs_m = {checks['max_abs_diff_vs_torch']:.2e}
straight_line_step12_over_cv = {{ {", ".join(f'"{k}" = {v}' for k, v in checks['straight_line_step12_over_cv'].items())} }}   # shipped model, zero noise, an agent on a straight line at constant speed: predicted distance at 4.8 s / constant velocity's
''']
    for s in list(SPLITS) + ["average"]:
        r = rows[s]
        head = f"[validation.{s}]"
        lines.append(head)
        if s != "average":
            lines.append(f"agents = {ev[s]['agents']}\nwindows = {ev[s]['windows']}")
        lines.append(f"ade_best_of_20 = {r3(r[0])}\nfde_best_of_20 = {r3(r[1])}\n"
                     f"ade_best_of_20_per_agent = {r3(r[2])}\nfde_best_of_20_per_agent = {r3(r[3])}\n"
                     f"ade_k1 = {r3(r[4])}\nfde_k1 = {r3(r[5])}\n"
                     f"ade_constant_velocity = {r3(r[6])}\nfde_constant_velocity = {r3(r[7])}\n"
                     f"sgan_ade_fde = [{SGAN[s][0]}, {SGAN[s][1]}]\n")
    sim_metrics = os.path.join(work, "eval", "sim", "metrics.json")
    es = json.load(open(sim_metrics)) if os.path.exists(sim_metrics) else None
    if es:
        lines.append(f"""[validation.simulated]             # the shipped model (it trained on other random scenarios)
data = "random scenarios seeds {SIM_TEST_SEEDS} (models/train/trajectory.py scenario(), never trained on), windows of 8 + 12 points at 0.4 s starting at every frame, at least 2 agents"
agents = {es['agents']}
windows = {es['windows']}
ade_best_of_20 = {r3(es['model20']['min_ade_scene'])}
fde_best_of_20 = {r3(es['model20']['min_fde_scene'])}
ade_best_of_20_per_agent = {r3(es['model20']['min_ade_agent'])}
fde_best_of_20_per_agent = {r3(es['model20']['min_fde_agent'])}
ade_k1 = {r3(es['model1']['ade'])}
fde_k1 = {r3(es['model1']['fde'])}
ade_constant_velocity = {r3(es['cv']['ade'])}
fde_constant_velocity = {r3(es['cv']['fde'])}
""")
    open(os.path.join(out, "card.toml"), "w").write("\n".join(lines))
    table = {s: [round(v, 3) for v in rows[s]] for s in rows}
    print(json.dumps({"columns": ["ade20_scene", "fde20_scene", "ade20_agent", "fde20_agent", "ade_k1", "fde_k1", "ade_cv", "fde_cv"],
                      "rows": table}, indent=1))


# ----------------------------------------------------------------------------------- main

def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["data", "train", "evaluate", "export", "card", "all"])
    ap.add_argument("--work", default="/tmp/trajectory")
    ap.add_argument("--out", default=os.path.join(ROOT, "models/trajectory/v1"))
    ap.add_argument("--splits", nargs="*", default=list(SPLITS) + ["all"],
                    help="which models to train / evaluate (the leave-one-out splits and 'all')")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--no-sim", action="store_true", help="ETH/UCY only (no simulated sessions)")
    a = ap.parse_args()
    import torch
    torch.set_num_threads(1)
    w = a.work
    if a.what in ("data", "all"):
        data(w, sim=not a.no_sim)
    if a.what in ("train", "all"):
        for s in a.splits:
            train(w, s, os.path.join(w, "runs", s), a.steps)
    if a.what in ("evaluate", "all"):
        for s in a.splits:
            if s in SPLITS:
                p = os.path.join(w, "runs", s, "model.onnx")
                export(os.path.join(w, "runs", s, "model.pt"), p)
                evaluate(w, s, p)
    if a.what in ("export", "all"):
        checks = export(os.path.join(w, "runs", "all", "model.pt"), os.path.join(a.out, "model.onnx"))
        json.dump(checks, open(os.path.join(w, "runs", "all", "checks.json"), "w"), indent=1)
        if os.path.exists(os.path.join(w, "data", "test-sim.npz")):  # the shipped model on held-out random scenarios
            evaluate(w, "sim", os.path.join(a.out, "model.onnx"))
    if a.what in ("card", "export", "all"):
        card(w, a.out)


if __name__ == "__main__":
    main()
