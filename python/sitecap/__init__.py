"""sitecap from Python: the `sitecap` binary this wheel installed (`find_sitecap`,
`run`), with the ONNX Runtime library of the `onnxruntime` wheel handed to it
(`environment`), and the fleet driver on Ray (`sitecap.fleet`, run as `sitecap fleet` or `python -m sitecap.fleet`).
"""

from ._bin import environment, find_sitecap, ort_library, run

__version__ = "0.1.0"
__all__ = ["environment", "find_sitecap", "ort_library", "run"]
