"""Finding the sitecap binary and the libraries it loads at run time.

The binary finds ONNX Runtime through ORT_DYLIB_PATH (replay/src/onnx_runtime.rs); here that
points at the library inside the `onnxruntime` wheel, a dependency of this one. OpenCV is a
system library the binary links against (Debian: libopencv-core410 and friends, which
`libopencv-dev` pulls in); a machine without it fails at start with the loader's message.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ORT_LIB = "libonnxruntime.so.1.31.1"


def find_sitecap() -> str:
    """The binary: SITECAP_BIN, else the one beside this interpreter's scripts, else PATH."""
    env = os.environ.get("SITECAP_BIN")
    if env:
        if not Path(env).is_file():
            raise FileNotFoundError(f"SITECAP_BIN points at {env}, which does not exist")
        return env
    for d in (sysconfig.get_path("scripts"), str(Path(sys.executable).parent)):
        p = Path(d) / "sitecap"
        if p.is_file():
            return str(p)
    found = shutil.which("sitecap")
    if found:
        return found
    raise FileNotFoundError("no sitecap binary: `pip install sitecap`, or set SITECAP_BIN")


def ort_library() -> str | None:
    """The ONNX Runtime library of the installed `onnxruntime` wheel, if there is one."""
    try:
        import onnxruntime  # noqa: PLC0415 (optional until a replay needs it)
    except ImportError:
        return None
    lib = Path(onnxruntime.__file__).parent / "capi" / ORT_LIB
    return str(lib) if lib.is_file() else None


def environment(base: dict | None = None) -> dict:
    """`base` (default os.environ) with ORT_DYLIB_PATH set to the wheel's library, unless
    it is set already."""
    env = dict(os.environ if base is None else base)
    if not env.get("ORT_DYLIB_PATH"):
        lib = ort_library()
        if lib:
            env["ORT_DYLIB_PATH"] = lib
    return env


def run(args: list[str], **kw) -> subprocess.CompletedProcess:
    """Runs `sitecap ARGS` with that environment, capturing text output."""
    kw.setdefault("capture_output", True)
    kw.setdefault("text", True)
    kw["env"] = environment(kw.get("env"))
    return subprocess.run([find_sitecap(), *args], **kw)
