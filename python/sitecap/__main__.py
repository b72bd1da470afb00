"""`python -m sitecap ARGS`: the binary, with the wheel's ONNX Runtime."""

import os
import sys

from ._bin import environment, find_sitecap

if __name__ == "__main__":
    exe = find_sitecap()
    os.execve(exe, [exe, *sys.argv[1:]], environment())
