#!/usr/bin/env python3
"""Makes the tiny ONNX models the bad-model tests of the predict and pose stages load: each
keeps or breaks the stage's contract on purpose. Runs by hand (needs torch and onnx):

  /work/torch-venv/bin/python tests/data/models/make.py

and writes tests/data/models/<name>/<version>/{model.onnx, card.toml}, a registry of its own.
"""
import hashlib
import os

import torch

HERE = os.path.dirname(os.path.abspath(__file__))


class NanFuture(torch.nn.Module):
    """Keeps the trajectory contract ([N, 8, 2], [K, N, 8] -> [K, N, 14, 2]), outputs NaN."""

    def forward(self, observed, noise):
        base = noise[:, :, :1].unsqueeze(2).expand(-1, -1, 14, 2)
        return base * 0.0 + observed.sum() * 0.0 + float("nan")


class ShortObservation(torch.nn.Module):
    """Observes 6 positions where the card says 8: refused at load."""

    def forward(self, observed, noise):
        last = observed[:, -1:, :].unsqueeze(0)
        return last.expand(noise.shape[0], -1, 14, -1) + noise[:, :, :1].unsqueeze(2) * 0.0


class NanPose(torch.nn.Module):
    """Keeps the pose contract ([B, 27, 17, 2] -> [B, 17, 3]), outputs NaN."""

    def forward(self, keypoints):
        j = keypoints[:, -1, :, :1].expand(-1, -1, 3)
        return j * 0.0 + float("nan")


# A standing person facing the camera in a 64x64 input (COCO-17 order), drawn inside the band
# a 16:9 frame letterboxes into (rows 16-48).
STANDING = [(32, 10), (33.5, 9), (30.5, 9), (35, 10), (29, 10), (38, 18), (26, 18), (40, 28), (24, 28),
            (41, 37), (23, 37), (36, 36), (28, 36), (36, 47), (28, 47), (36, 58), (28, 58)]


class ConstantPerson(torch.nn.Module):
    """The YOLO-pose layout [1, 4 + 1 + 17*3, 84] of a 64x64 input: anchor 0 is one person
    (box the whole input, score 0.9, the STANDING keypoints with visibility `vis`, or NaN
    keypoints), every other anchor scores 0. Its input only feeds a zero."""

    def __init__(self, vis=0.9, nan=False):
        super().__init__()
        out = torch.zeros(1, 56, 84)
        out[0, :5, 0] = torch.tensor([32.0, 32.0, 64.0, 64.0, 0.9])
        for k, (x, y) in enumerate(STANDING):
            out[0, 5 + 3 * k: 8 + 3 * k, 0] = torch.tensor([32 + (x - 32) * 0.57, 16 + (y - 4) * 32 / 56, vis])
        if nan:
            out[0, 5:, 0] = float("nan")
        self.register_buffer("out", out)

    def forward(self, images):
        return self.out + images.mean() * 0.0


def keypoint_models():
    kp = '\n[keypoints]\ncount = {count}\ndims = 3\norder = "coco17"\n'
    inp = 'name = "images"\nshape = [1, 3, 64, 64]\npreprocess = "letterbox"'
    out = 'name = "output0"\nshape = [1, 56, 84]\nlayout = "yolov8-pose"'
    for version, module, count in [("constant", ConstantPerson(), 17), ("hidden", ConstantPerson(vis=0.1), 17),
                                   ("nan", ConstantPerson(nan=True), 17), ("count16", ConstantPerson(), 16)]:
        d = os.path.join(HERE, "keypoints", version)
        sha = export(module, (torch.zeros(1, 3, 64, 64),), ["images"], ["output0"], None, os.path.join(d, "model.onnx"))
        card(os.path.join(d, "card.toml"), "keypoints", version, sha, "keypoints", inp, out, kp.format(count=count))


def export(module, inputs, names, outputs, dynamic, path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.onnx.export(module, inputs, path, input_names=names, output_names=outputs,
                      dynamic_axes=dynamic, opset_version=17, dynamo=False)
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def card(path, name, version, sha, task, inp, out, extra=""):
    with open(path, "w") as f:
        f.write(f'name = "{name}"\nversion = "{version}"\nsha256 = "{sha}"\ntask = "{task}"\n'
                f'description = "test model: {version}"\n\n[input]\n{inp}\n\n[output]\n{out}\n{extra}')


def main():
    traj_contract = ('\n[contract]\nstep_s = 0.4\nobserved = 8\npredicted = 14\n\n'
                     '[noise]\nname = "noise"\nshape = [-1, -1, 8]\n')
    for version, module, t_obs in [("nan", NanFuture(), 8), ("short", ShortObservation(), 6)]:
        d = os.path.join(HERE, "trajectory", version)
        sha = export(module, (torch.zeros(3, t_obs, 2), torch.zeros(20, 3, 8)), ["observed", "noise"],
                     ["future"], {"observed": {0: "N"}, "noise": {0: "K", 1: "N"}, "future": {0: "K", 1: "N"}},
                     os.path.join(d, "model.onnx"))
        card(os.path.join(d, "card.toml"), "trajectory", version, sha, "predict",
             'name = "observed"\nshape = [-1, 8, 2]', 'name = "future"\nshape = [-1, -1, 14, 2]', traj_contract)
    d = os.path.join(HERE, "pose", "nan")
    sha = export(NanPose(), (torch.zeros(2, 27, 17, 2),), ["keypoints"], ["joints"],
                 {"keypoints": {0: "B"}, "joints": {0: "B"}}, os.path.join(d, "model.onnx"))
    card(os.path.join(d, "card.toml"), "pose", "nan", sha, "pose",
         'name = "keypoints"\nshape = [-1, 27, 17, 2]', 'name = "joints"\nshape = [-1, 17, 3]')


if __name__ == "__main__":
    import sys
    # `make.py keypoints` makes only the keypoint models (the others stay as committed).
    keypoint_models() if sys.argv[1:] == ["keypoints"] else (main(), keypoint_models())
