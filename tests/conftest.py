"""Test-session settings shared by every test module.

Numerical libraries run single-threaded in the tests: results are deterministic, and on a small
CI machine oversubscribed OpenMP threads (torch, open3d) would spin against each other.
"""
import os

for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
    os.environ.setdefault(var, "1")
