"""Error bounds for the tests' numerical oracles: each tolerance is what the computation can guarantee.

EPS is the machine epsilon (2.2e-16, twice the unit roundoff u). `roundings(n, scale)` = n (EPS scale + ETA) bounds
n chained roundings on values of magnitude `scale` (twice Higham's gamma_n = n u / (1 - n u), and an underflow's
absolute error each); the others bound a library reference's error by its condition number times EPS, so they hold
whichever BLAS kernel computes it (OPENBLAS_CORETYPE changes the rounding, not the bound).
"""
from __future__ import annotations

import numpy as np
from scipy import linalg

EPS = float(np.finfo(float).eps)
ETA = float(np.finfo(float).smallest_subnormal)  # 4.9e-324


def roundings(n: int, scale: float = 1.0) -> float:
    """n (EPS |scale| + ETA): n floating-point operations on values of magnitude scale (libm's exp, sin, sqrt: one
    each, being correctly rounded to within 1 ulp). ETA, the smallest subnormal, is the absolute error a product or
    quotient may make when it underflows (Higham's model with gradual underflow, fl(x op y) = (x op y)(1 + d) + e,
    |e| <= ETA / 2): on values near zero the relative bound alone is zero."""
    return n * (EPS * abs(scale) + ETA)


def expm_atol(A: np.ndarray) -> float:
    """Frobenius-norm error bound of `scipy.linalg.expm(A)`: the scaling-and-squaring algorithm's backward error
    (<= u) amplified by the relative condition number `expm_cond(A)`, plus n roundings of the n-term products
    that evaluate it, on ||e^A||."""
    n = A.shape[0]
    return (linalg.expm_cond(A) + n) * EPS * float(np.linalg.norm(linalg.expm(A)))


def lyapunov_atol(A: np.ndarray, X: np.ndarray) -> float:
    """Frobenius-norm error bound of `solve_continuous_lyapunov(A, Q)` with solution X (Bartels-Stewart): its
    residual is <= 2 n EPS ||A|| ||X||, and the Lyapunov operator I (x) A + A (x) I amplifies a residual by at most
    1 / sep, sep its smallest singular value (Higham, Accuracy and Stability, ch. 16)."""
    n = A.shape[0]
    sep = np.linalg.svd(np.kron(np.eye(n), A) + np.kron(A, np.eye(n)), compute_uv=False)[-1]
    return 2 * n * EPS * float(np.linalg.norm(A) * np.linalg.norm(X)) / sep


def dot_atol(*pairs) -> np.ndarray:
    """Elementwise error bound of a sum of matrix products A B + C D + ...: 2 n EPS (|A| |B| + |C| |D| + ...)
    (n-term dot products, computed here and once more by the code under test), given as (A, B), (C, D), ..."""
    n = max(a.shape[-1] for a, _ in pairs)
    return 2 * n * EPS * sum(np.abs(a) @ np.abs(b) for a, b in pairs)
