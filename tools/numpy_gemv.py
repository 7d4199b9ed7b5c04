#!/usr/bin/env python3
"""Can compiled code compute the controller's 4 x 4 products with numpy's own bits?

    .venv/bin/python tools/numpy_gemv.py [--cases 20000]

The law's products (`T_SYNC @ e`, `(I + beta T) @ e`, par4_control.controllers) go through numpy's
matmul. For a C-ordered (m, n) float64 matrix times a vector, numpy calls its bundled OpenBLAS as
cblas_dgemv(ColMajor, Trans, n, m, 1.0, A, n, x, 1, 0.0, y, 1) (numpy/_core/src/umath/matmul.c.src,
DOUBLE_gemv). The OpenBLAS kernels use FMA, so a plain loop of multiply-adds rounds differently.
This probe calls that same function of the same library from ctypes, as a compiled node core
would from C (issue 9). For random matrices and for the law's own two, it compares that call, and
a plain loop in the same order, with `A @ x` byte for byte and prints the counts.
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import os

import numpy as np

COL_MAJOR, TRANS = 102, 112  # CBLAS_ORDER, CBLAS_TRANSPOSE


def numpy_dgemv() -> ctypes._CFuncPtr:
    """numpy's bundled OpenBLAS dgemv: the library numpy itself loaded (ILP64, scipy_ prefix)."""
    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs", "libscipy_openblas64_*.so"))
    if not libs:
        raise SystemExit("this numpy bundles no scipy-openblas64 (numpy.show_config() says which BLAS it has)")
    f = ctypes.CDLL(libs[0]).scipy_cblas_dgemv64_
    dp, i64 = ctypes.POINTER(ctypes.c_double), ctypes.c_int64
    f.argtypes = [ctypes.c_int, ctypes.c_int, i64, i64, ctypes.c_double, dp, i64, dp, i64, ctypes.c_double, dp, i64]
    f.restype = None
    return f


def count(gemv: ctypes._CFuncPtr, matrices, vectors) -> tuple[int, int]:
    """(cases where numpy's dgemv, a plain loop) give `A @ x`'s bytes."""
    dp = ctypes.POINTER(ctypes.c_double)
    y = np.zeros(4)
    same_blas = same_loop = 0
    for a, x in zip(matrices, vectors, strict=True):
        a, x = np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(x, dtype=float)
        ref = (a @ x).tobytes()
        gemv(COL_MAJOR, TRANS, 4, 4, 1.0, a.ctypes.data_as(dp), 4, x.ctypes.data_as(dp), 1, 0.0,
             y.ctypes.data_as(dp), 1)
        same_blas += y.tobytes() == ref
        loop = np.array([((a[i, 0] * x[0] + a[i, 1] * x[1]) + a[i, 2] * x[2]) + a[i, 3] * x[3] for i in range(4)])
        same_loop += loop.tobytes() == ref
    return same_blas, same_loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=20000)
    args = ap.parse_args()
    from par4_control.controllers import T_SYNC, Gains

    gemv, n, rng = numpy_dgemv(), args.cases, np.random.default_rng(0)
    scales = rng.uniform(0.1, 100.0, (n, 1, 1))
    cases = {
        "random 4 x 4": (rng.normal(size=(n, 4, 4)) * scales, rng.normal(size=(n, 4))),
        "T_SYNC (eq. 12), errors of 1e-6..1e-1 rad": (
            [T_SYNC] * n, rng.normal(size=(n, 4)) * 10.0 ** rng.uniform(-6, -1, (n, 1))),
        "I + beta T (eq. 14), config/par4.yaml's beta": (
            [Gains.configured().coupling()] * n, rng.normal(size=(n, 4)) * 10.0 ** rng.uniform(-6, -1, (n, 1))),
    }
    for name, (matrices, vectors) in cases.items():
        blas, loop = count(gemv, matrices, vectors)
        print(f"{name}: numpy's own cblas_dgemv gives A @ x byte for byte in {blas} of {n} cases, "
              f"a plain loop in {loop} of {n}")


if __name__ == "__main__":
    main()
