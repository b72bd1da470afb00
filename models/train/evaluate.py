#!/usr/bin/env python3
"""Evaluate an exported sitecap detector (ONNX) on held-out frames through onnxruntime.

  * letterbox exactly as the model contract says (detector.letterbox_frame),
  * score threshold (default 0.001), class-wise greedy NMS at IoU 0.5 (numpy), at most
    300 detections per frame,
  * PASCAL VOC 11-point AP at IoU 0.5 per class and overall (mean over classes), plus
    COCO-style 101-point AP50 and AP50:95,
  * ONNX Runtime inference time per frame with 1 intra-op thread (model run only, and the
    NMS post-processing separately),
  * optionally writes the model card (card.toml) from the training checkpoint and the results.

Run by hand, never in CI. Example:
  python evaluate.py --onnx ../detector/v1/model.onnx --test-cache /work/detector-data/cache/test \
      --checkpoint /work/detector-data/runs/v1/last.pt --card ../detector/v1/card.toml
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import detector as D  # noqa: E402


# ------------------------------------------------------------------ post-processing

def iou_one_to_many(box, boxes):
    x1 = np.maximum(box[0], boxes[:, 0])
    y1 = np.maximum(box[1], boxes[:, 1])
    x2 = np.minimum(box[2], boxes[:, 2])
    y2 = np.minimum(box[3], boxes[:, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    a = (box[2] - box[0]) * (box[3] - box[1])
    b = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    return inter / np.maximum(a + b - inter, 1e-9)


def nms(boxes, scores, iou_thr):
    """Greedy NMS; returns kept indices in descending score order."""
    order = np.argsort(-scores, kind="stable")
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if order.size == 1:
            break
        ious = iou_one_to_many(boxes[i], boxes[order[1:]])
        order = order[1:][ious <= iou_thr]
    return np.array(keep, dtype=np.int64)


def postprocess(out, conf=0.001, iou_thr=0.5, max_det=300, pre_nms=3000):
    """output0 [1, 4+C, N] -> (boxes xyxy in 1280x720 frame pixels [K,4], scores [K], classes [K])."""
    o = out[0]
    xywh, sc = o[:4].T, o[4:].T            # N,4  N,C
    # every (anchor, class) pair above the threshold is a candidate (multi-label)
    ai, ci = np.nonzero(sc > conf)
    s = sc[ai, ci]
    if s.size > pre_nms:
        top = np.argsort(-s, kind="stable")[:pre_nms]
        ai, ci, s = ai[top], ci[top], s[top]
    b = xywh[ai]
    xyxy = np.stack([b[:, 0] - b[:, 2] / 2, b[:, 1] - b[:, 3] / 2,
                     b[:, 0] + b[:, 2] / 2, b[:, 1] + b[:, 3] / 2], 1)
    # undo the letterbox: remove the pad, divide by the scale, clip to the frame
    xyxy[:, [1, 3]] -= D.PAD_TOP
    xyxy /= D.SCALE
    xyxy[:, [0, 2]] = np.clip(xyxy[:, [0, 2]], 0, D.SRC_W)
    xyxy[:, [1, 3]] = np.clip(xyxy[:, [1, 3]], 0, D.SRC_H)
    kb, ks, kc = [], [], []
    for c in np.unique(ci):
        m = ci == c
        k = nms(xyxy[m], s[m], iou_thr)
        kb.append(xyxy[m][k]); ks.append(s[m][k]); kc.append(np.full(len(k), c))
    if not kb:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64)
    kb, ks, kc = np.concatenate(kb), np.concatenate(ks), np.concatenate(kc)
    top = np.argsort(-ks, kind="stable")[:max_det]
    return kb[top], ks[top], kc[top]


def gt_to_frame(lab):
    """cache labels (cls, xyxy in letterboxed pixels) -> classes, xyxy in frame pixels."""
    b = lab[:, 1:5].copy()
    b[:, [1, 3]] -= D.PAD_TOP
    b /= D.SCALE
    return lab[:, 0].astype(np.int64), b


# ------------------------------------------------------------------ metrics

def match_class(dets, gts, thr):
    """dets: list of (img, score, box); gts: {img: [M,4]} -> tp flags (score-sorted), n_gt."""
    n_gt = sum(len(v) for v in gts.values())
    dets = sorted(dets, key=lambda d: -d[1])
    used = {k: np.zeros(len(v), bool) for k, v in gts.items()}
    tp = np.zeros(len(dets), bool)
    for j, (img, _, box) in enumerate(dets):
        g = gts.get(img)
        if g is None or len(g) == 0:
            continue
        ious = iou_one_to_many(box, g)
        k = int(np.argmax(ious))
        if ious[k] >= thr and not used[img][k]:
            used[img][k] = True
            tp[j] = True
    return tp, n_gt


def pr_curve(tp, n_gt):
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    rec = ctp / max(n_gt, 1)
    prec = ctp / np.maximum(ctp + cfp, 1e-9)
    return rec, prec


def ap_voc11(rec, prec):
    """PASCAL VOC 2007 11-point AP: mean over t in {0, 0.1, ..., 1} of max precision at recall >= t."""
    ap = 0.0
    for t in np.linspace(0, 1, 11):
        p = prec[rec >= t]
        ap += (p.max() if p.size else 0.0) / 11.0
    return float(ap)


def ap_coco101(rec, prec):
    """COCO-style: precision envelope sampled at 101 recall points."""
    if rec.size == 0:
        return 0.0
    env = np.maximum.accumulate(prec[::-1])[::-1]
    ap = 0.0
    for t in np.linspace(0, 1, 101):
        i = np.searchsorted(rec, t, side="left")
        ap += (env[i] if i < env.size else 0.0) / 101.0
    return float(ap)


def evaluate_detections(all_dets, all_gts, n_classes):
    """all_dets: per image (boxes, scores, classes); all_gts: per image (classes, boxes)."""
    res = {"per_class": {}}
    voc, c50, c5095 = [], [], []
    for c in range(n_classes):
        dets = [(i, float(s), b) for i, (bx, sc, cl) in enumerate(all_dets)
                for b, s, k in zip(bx, sc, cl) if k == c]
        gts = {i: gb[gc == c] for i, (gc, gb) in enumerate(all_gts)}
        n_gt = sum(len(v) for v in gts.values())
        if n_gt == 0:
            res["per_class"][D.CLASSES[c]] = {"n_gt": 0}
            continue
        tp, _ = match_class(dets, gts, 0.5)
        rec, prec = pr_curve(tp, n_gt)
        a_voc, a50 = ap_voc11(rec, prec), ap_coco101(rec, prec)
        a_all = [a50]
        for thr in np.arange(0.55, 0.951, 0.05):
            tpt, _ = match_class(dets, gts, float(thr))
            r_, p_ = pr_curve(tpt, n_gt)
            a_all.append(ap_coco101(r_, p_))
        res["per_class"][D.CLASSES[c]] = {
            "n_gt": int(n_gt), "ap_voc11": round(a_voc, 4), "ap50_coco": round(a50, 4),
            "ap50_95_coco": round(float(np.mean(a_all)), 4),
            "max_recall": round(float(rec[-1]) if rec.size else 0.0, 4)}
        voc.append(a_voc); c50.append(a50); c5095.append(float(np.mean(a_all)))
    res["map_voc11"] = round(float(np.mean(voc)), 4)
    res["map50_coco"] = round(float(np.mean(c50)), 4)
    res["map50_95_coco"] = round(float(np.mean(c5095)), 4)
    return res


# ------------------------------------------------------------------ running the model

def make_session(onnx_path, threads=1):
    import onnxruntime as ort
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(onnx_path, so, providers=["CPUExecutionProvider"])


def check_contract(sess):
    i, o = sess.get_inputs(), sess.get_outputs()
    assert len(i) == 1 and i[0].name == "images" and i[0].shape == [1, 3, D.IN_H, D.IN_W], i
    assert i[0].type == "tensor(float)"
    n = D.anchor_count()
    assert len(o) == 1 and o[0].name == "output0" and o[0].shape == [1, 4 + D.NC, n], o
    assert o[0].type == "tensor(float)"


def to_input(img_u8):
    return np.ascontiguousarray(img_u8.transpose(2, 0, 1)[None].astype(np.float32) / 255.0)


def eval_frames(sess, frames, conf, iou, max_det):
    all_dets, all_gts, t_post = [], [], []
    for img, lab in frames:
        out = sess.run(["output0"], {"images": to_input(img)})[0]
        t = time.perf_counter()
        all_dets.append(postprocess(out, conf, iou, max_det))
        t_post.append(time.perf_counter() - t)
        all_gts.append(gt_to_frame(lab))
    res = evaluate_detections(all_dets, all_gts, D.NC)
    res["n_frames"] = len(all_gts)
    res["n_gt"] = int(sum(len(g[0]) for g in all_gts))
    res["nms_ms_per_frame"] = round(1000 * float(np.median(t_post)), 3)
    return res


def cache_frames(prefix):
    ds = D.CachedSet(prefix)
    return ((ds.images[i], ds.labels[i]) for i in range(len(ds)))


def run_eval(args):
    sess = make_session(args.onnx, 1)
    check_contract(sess)
    if args.test_cache:
        frames = lambda: cache_frames(args.test_cache)  # noqa: E731
    else:
        items = D.list_split(args.dirs, ["train", "val"])
        frames = lambda: ((D.letterbox_frame(D.load_frame(a)), D.read_labels(b)) for a, b in items)  # noqa: E731
    res = eval_frames(sess, frames(), args.conf, args.iou, args.max_det)
    res["conf"], res["nms_iou"], res["max_det"] = args.conf, args.iou, args.max_det
    if args.extra_cache:
        res["extra"] = eval_frames(sess, cache_frames(args.extra_cache), args.conf, args.iou, args.max_det)
    # timing: model run alone, 1 intra-op thread, on real frames
    xs = [to_input(img) for k, (img, _) in zip(range(8), frames())]
    for k in range(10):
        sess.run(["output0"], {"images": xs[k % len(xs)]})
    ts = []
    for k in range(args.bench):
        t = time.perf_counter()
        sess.run(["output0"], {"images": xs[k % len(xs)]})
        ts.append(time.perf_counter() - t)
    res["ort_ms_per_frame_median"] = round(1000 * float(np.median(ts)), 2)
    res["ort_ms_per_frame_mean"] = round(1000 * float(np.mean(ts)), 2)
    res["ort_ms_per_frame_min"] = round(1000 * float(np.min(ts)), 2)
    import onnxruntime as ort
    res["onnxruntime"] = ort.__version__
    return res


# ------------------------------------------------------------------ the model card

def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _q(s):
    return json.dumps(s)   # a TOML basic string is JSON-compatible for these contents


def write_card(path, onnx_path, ck, res, test_desc, version, description, hw, extra_desc="", also=(),
               data_desc="sitecap simulate --export-yolo, the train split (4 of every 5 frames) of each session below"):
    import torch  # noqa: F401  (checkpoint already loaded by caller)
    P = ck["preset"]
    import re
    caches = ck["train_cache"] if isinstance(ck["train_cache"], list) else [ck["train_cache"]]
    counts = {}
    for pre in caches:
        with open(pre + ".json") as f:
            meta = json.load(f)
        for img in meta["images"]:
            m = re.match(r"^(.*)-s(\d+)-\d+\.jpg$", os.path.basename(img))
            key = (m.group(1), int(m.group(2))) if m else ("?", 0)
            counts[key] = counts.get(key, 0) + 1
    scen = sorted({k[0] for k in counts})
    lines = []
    w = lines.append
    w(f'name = "detector"')
    w(f'version = {_q(version)}')
    w(f'sha256 = "{sha256(onnx_path)}"')
    w(f'task = "detect"')
    w(f'description = {_q(description)}')
    w(f'classes = {json.dumps(D.CLASSES)}')
    w(f'trained_by = "models/train/detector.py"')
    w(f'evaluated_by = "models/train/evaluate.py"')
    w(f'size_bytes = {os.path.getsize(onnx_path)}')
    w(f'opset = 17')
    w('')
    w('[input]')
    w('name = "images"')
    w(f'shape = [1, 3, {D.IN_H}, {D.IN_W}]')
    w('dtype = "float32"')
    w('layout = "NCHW"')
    w('color = "RGB"')
    w('range = [0.0, 1.0]')
    w('')
    w('[input.letterbox]')
    w(f'source_size = [{D.SRC_W}, {D.SRC_H}]   # width, height of the frames it was trained on')
    w('scale = "min(640 / frame_width, 384 / frame_height)"   # 0.5 for 1280x720')
    w('resize = "area (2x2 mean at scale 0.5; cv2 INTER_AREA / INTER_LINEAR give the same)"')
    w('resized_size = [640, 360]')
    w('pad = "centered: (640 - resized_w) / 2 left/right, (384 - resized_h) / 2 top/bottom (12 rows top, 12 bottom for 1280x720)"')
    w('pad_value = 114                 # on the 0-255 scale, i.e. 114/255 in the input tensor')
    w('unletterbox = "frame = (input - pad_offset) / scale"')
    w('')
    w('[output]')
    w('name = "output0"')
    w(f'shape = [1, {4 + D.NC}, {D.anchor_count()}]')
    w('dtype = "float32"')
    w('layout = "yolov8"               # rows 0-3 cx, cy, w, h in input pixels; rows 4.. class scores')
    w('scores = "sigmoid"              # already in [0, 1]; no objectness row')
    w('nms = false                     # class-wise NMS is the caller\'s')
    w(f'strides = {list(D.STRIDES)}    # anchor points row-major per level, levels in this order')
    w('')
    w('[training]')
    w(f'data = {_q(data_desc)}')
    w(f'scenarios = {json.dumps(scen)}')
    for sc in scen:
        seeds = sorted(k[1] for k in counts if k[0] == sc)
        w(f'{sc.replace("-", "_")}_seeds = {json.dumps(seeds)}')
        w(f'{sc.replace("-", "_")}_frames = {sum(counts[(sc, x)] for x in seeds)}')
    if "random-site" in scen:
        w('random_site = "scenario files written by `detector.py scenarios --seeds S` (random layouts), simulated with --seed S"')
    w(f'frames = {ck["n_train"]}')
    w(f'seed = {ck["seed"]}')
    if ck.get("init_onnx"):   # a step budget (--steps), not whole epochs
        w(f'epochs = {round(ck["step"] * P["batch"] / ck["n_train"], 2)}')
    else:
        w(f'epochs = {P["epochs"]}')
    w(f'steps = {ck["step"]}')
    w(f'batch = {P["batch"]}')
    w(f'lr = {P["lr"]}')
    w('optimizer = "AdamW, cosine schedule, EMA of weights (the EMA weights are exported)"')
    w('augment = "horizontal flip, brightness/contrast jitter"')
    w(f'input_size = [{D.IN_W}, {D.IN_H}]')
    w(f'widths = {list(P["widths"])}')
    w(f'neck = {list(P["neck"])}')
    w(f'head = {list(P["head"])}')
    w(f'depth = {list(P["depth"])}')
    w(f'wall_time_s = {round(ck["elapsed"])}')
    w(f'hardware = {_q(hw)}')
    if ck.get("init_onnx"):
        w('from_scratch = false')
        w(f'fine_tuned_from = {_q(ck["init_onnx"])}   # every weight, BatchNorm folded (detector.py load_onnx_weights)')
        w(f'fine_tuned_from_sha256 = "{sha256(ck["init_onnx"])}"')
        w('batchnorm = "frozen statistics during fine-tuning (the folded identity); scale and shift trained"')
    else:
        w('from_scratch = true             # no pretrained weights')
    w('')
    w('[validation]')
    w(f'held_out = {_q(test_desc)}')
    w(f'frames = {res["n_frames"]}')
    w(f'objects = {res["n_gt"]}')
    proto = "score > %s, class-wise greedy NMS IoU %s, max %s per frame, boxes matched at IoU 0.5 in frame pixels" % (
        res["conf"], res["nms_iou"], res["max_det"])
    w(f'protocol = {_q(proto)}')
    w('caveat = "objects the simulator marks ignore (a dust cloud over half the box, or under half of it in the frame) are left out of the YOLO export, so detecting one counts as a false positive here"')
    w(f'map_voc11 = {res["map_voc11"]}          # PASCAL VOC 11-point, IoU 0.5, mean over classes')
    w(f'map50_coco = {res["map50_coco"]}        # 101-point interpolation, IoU 0.5')
    w(f'map50_95_coco = {res["map50_95_coco"]}')
    w(f'inference_ms_per_frame = {res["ort_ms_per_frame_median"]}   # ONNX Runtime {res["onnxruntime"]}, 1 intra-op thread, median, model run only')
    w(f'inference_ms_per_frame_mean = {res["ort_ms_per_frame_mean"]}')
    w(f'nms_ms_per_frame = {res["nms_ms_per_frame"]}   # numpy reference post-processing at score > {res["conf"]}')
    w(f'measured_on = {_q(hw)}')
    w('')
    w('[validation.map_voc11_per_class]')
    for c in D.CLASSES:
        pc = res["per_class"].get(c, {})
        if "ap_voc11" in pc:
            w(f'{_q(c)} = {pc["ap_voc11"]}')
    w('')
    w('[validation.ap50_coco_per_class]')
    for c in D.CLASSES:
        pc = res["per_class"].get(c, {})
        if "ap50_coco" in pc:
            w(f'{_q(c)} = {pc["ap50_coco"]}')
    w('')
    w('[validation.objects_per_class]')
    for c in D.CLASSES:
        w(f'{_q(c)} = {res["per_class"].get(c, {}).get("n_gt", 0)}')
    if "extra" in res:
        x = res["extra"]
        w('')
        w('[validation.second_held_out]')
        w(f'held_out = {_q(extra_desc)}')
        w(f'frames = {x["n_frames"]}')
        w(f'objects = {x["n_gt"]}')
        w(f'map_voc11 = {x["map_voc11"]}')
        w(f'map50_coco = {x["map50_coco"]}')
        w(f'map50_95_coco = {x["map50_95_coco"]}')
        w('')
        w('[validation.second_held_out.map_voc11_per_class]')
        for c in D.CLASSES:
            pc = x["per_class"].get(c, {})
            if "ap_voc11" in pc:
                w(f'{_q(c)} = {pc["ap_voc11"]}')
    for key, desc, jpath in also:
        with open(jpath) as f:
            x = json.load(f)
        w('')
        w(f'[validation.{key}]')
        w(f'held_out = {_q(desc)}')
        w(f'frames = {x["n_frames"]}')
        w(f'objects = {x["n_gt"]}')
        w(f'map_voc11 = {x["map_voc11"]}')
        w(f'map50_coco = {x["map50_coco"]}')
        w(f'map50_95_coco = {x["map50_95_coco"]}')
        for table, field in (("map_voc11_per_class", "ap_voc11"), ("ap50_coco_per_class", "ap50_coco"),
                             ("objects_per_class", "n_gt")):
            w('')
            w(f'[validation.{key}.{table}]')
            for c in D.CLASSES:
                pc = x["per_class"].get(c, {})
                if pc.get("n_gt", 0) > 0 and field in pc:
                    w(f'{_q(c)} = {pc[field]}')
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--test-cache", help="cache written by `detector.py cache` (fast)")
    ap.add_argument("--dirs", nargs="+", help="or: YOLO export directories (all splits) read from JPEG")
    ap.add_argument("--conf", type=float, default=0.001)
    ap.add_argument("--iou", type=float, default=0.5)
    ap.add_argument("--max-det", type=int, default=300)
    ap.add_argument("--bench", type=int, default=100, help="timed runs")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--checkpoint", help="training checkpoint (for the card)")
    ap.add_argument("--card", help="write the model card here")
    ap.add_argument("--version", default=None)
    ap.add_argument("--description", default="")
    ap.add_argument("--test-desc", default="busy-site seeds 101 and 102, all 600 frames (seeds not used in training)")
    ap.add_argument("--extra-cache", help="a second held-out cache, reported separately")
    ap.add_argument("--extra-desc", default="site-b: a scenario file with the busy-site classes in another layout, "
                    "a higher camera at another heading (in models/train/README.md), seed 201, all 300 frames")
    ap.add_argument("--hardware", default="this 2-core machine (shared), 1 thread")
    ap.add_argument("--also", nargs=3, action="append", default=[], metavar=("KEY", "DESC", "JSON"),
                    help="another held-out set for the card: [validation.KEY] from an earlier --json")
    ap.add_argument("--data-desc", default="sitecap simulate --export-yolo, the train split (4 of every 5 frames) of each session below")
    a = ap.parse_args()
    assert a.test_cache or a.dirs
    res = run_eval(a)
    print(json.dumps(res, indent=1))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(res, f, indent=1)
    if a.card:
        import torch
        ck = torch.load(a.checkpoint, map_location="cpu", weights_only=False)
        write_card(a.card, a.onnx, ck, res, a.test_desc, a.version or ck["version"], a.description, a.hardware,
                   a.extra_desc, a.also, a.data_desc)


if __name__ == "__main__":
    main()
