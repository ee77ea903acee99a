"""A fixed amount of work, timed on this machine now, printed beside every benchmark's figures
(issue 16 target 5): the machine's speed moves 1.7-3.3x from day to day and within minutes, so a
figure is only comparable to another taken with a similar calibration.

Two loops: pure-Python floats (the interpreter: the server, the agents' control loops) and numpy
(the batched laws). ``python bench/calibrate.py`` prints them as JSON.
"""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np


def calibration() -> dict[str, float]:
    """Milliseconds for 1 M ``math.sqrt`` additions in Python and 200 numpy sin passes over 100 k
    floats, and the 1-minute load average when measured."""
    t0 = time.perf_counter()
    acc = 0.0
    for i in range(1_000_000):
        acc += math.sqrt(i) * 1e-9
    py_s = time.perf_counter() - t0
    a = np.linspace(0.0, 1.0, 100_000)
    t0 = time.perf_counter()
    for _ in range(200):
        a = np.sin(a) * 0.5 + 0.25
    return {
        "python_1M_sqrt_loop_ms": round(py_s * 1e3, 1),
        "numpy_200x_sin_100k_ms": round((time.perf_counter() - t0) * 1e3, 1),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }


if __name__ == "__main__":
    print(json.dumps(calibration()))
