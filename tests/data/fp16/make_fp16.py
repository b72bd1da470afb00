"""Makes detector-v1-fp16.onnx: the shipped detector@v1 (ours, models/detector/v1) with every
weight and tensor in float16, input and output included, for tests/fp16.rs. Run by hand with
a venv that has onnx, onnxruntime and onnxconverter-common (e.g. /work/ml-venv):

    python tests/data/fp16/make_fp16.py

The one Cast of the graph (it makes Resize's float32 scales) is kept out of the conversion:
onnxconverter-common would otherwise leave it casting to float32 into a float16 graph.
"""
import os

import numpy as np
import onnx
import onnxruntime as ort
from onnxconverter_common import float16

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(os.path.dirname(os.path.dirname(HERE)))
SRC = os.path.join(ROOT, "models", "detector", "v1", "model.onnx")
OUT = os.path.join(HERE, "detector-v1-fp16.onnx")


def main():
    m = onnx.load(SRC)
    h = float16.convert_float_to_float16(m, keep_io_types=False, node_block_list=["/Cast"])
    h.doc_string = "sitecap detector@v1 converted to float16 by tests/data/fp16/make_fp16.py"
    onnx.checker.check_model(h)
    onnx.save(h, OUT)
    # The half model must still be the detector: same raw output to fp16 precision.
    x = np.random.RandomState(0).rand(1, 3, 384, 640).astype(np.float16)
    half = ort.InferenceSession(OUT, providers=["CPUExecutionProvider"]).run(None, {"images": x})[0]
    full = ort.InferenceSession(SRC, providers=["CPUExecutionProvider"]).run(
        None, {"images": x.astype(np.float32)})[0]
    box = np.abs(half[0, :4].astype(np.float32) - full[0, :4]).max()
    score = np.abs(half[0, 4:].astype(np.float32) - full[0, 4:]).max()
    print(f"{OUT}: {os.path.getsize(OUT)} bytes; max diff to fp32: boxes {box:.3f} px, "
          f"scores {score:.2e}")


if __name__ == "__main__":
    main()
