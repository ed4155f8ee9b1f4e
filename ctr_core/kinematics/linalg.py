"""Small dense linear algebra for the compiled kernels (no allocation beyond the result, no LAPACK calls)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def put(dst, start, src):
    """dst[start : start + len(src)] = src, element by element.  numba compiles a slice assignment from an array
    with a shape-mismatch error message built from strings (numba.np.arrayobj.raise_with_shape_context), several
    seconds of compile time in every kernel that has one; this loop has none."""
    for i in range(src.shape[0]):
        dst[start + i] = src[i]


@njit(cache=True, inline="always")
def det3(a00, a01, a02, a10, a11, a12, a20, a21, a22):
    """Determinant of the 3×3 matrix [[a00, a01, a02], [a10, a11, a12], [a20, a21, a22]] (cofactors of row 0)."""
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


@njit(cache=True, inline="always")
def det(A, n):
    """Determinant of the leading n×n block of A (Gaussian elimination with partial pivoting)."""
    if n == 1:
        return A[0, 0]
    if n == 2:
        return A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if n == 3:
        return det3(A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2])
    M = A[:n, :n].copy()
    d = 1.0
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return 0.0
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            d = -d
        d *= M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] / M[k, k]
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
    return d


@njit(cache=True)
def eliminate(A, B):
    """X = A⁻¹ B for small square A (n,n) and B (n,m), Gaussian elimination with partial pivoting.

    Returns (X, ok); ok is False, and X unfinished, when a pivot is exactly zero (A singular)."""
    n = A.shape[0]
    M = A.copy()
    X = B.copy()
    m = X.shape[1]
    for k in range(n):
        p = k
        for i in range(k + 1, n):
            if abs(M[i, k]) > abs(M[p, k]):
                p = i
        if M[p, k] == 0.0:
            return X, False
        if p != k:
            for j in range(n):
                M[k, j], M[p, j] = M[p, j], M[k, j]
            for j in range(m):
                X[k, j], X[p, j] = X[p, j], X[k, j]
        piv = M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] / piv
            for j in range(k, n):
                M[i, j] -= f * M[k, j]
            for j in range(m):
                X[i, j] -= f * X[k, j]
    for k in range(n - 1, -1, -1):
        for j in range(m):
            acc = X[k, j]
            for i in range(k + 1, n):
                acc -= M[k, i] * X[i, j]
            X[k, j] = acc / M[k, k]
    return X, True


@njit(cache=True)
def solve_linear(A, B):
    """X = A⁻¹ B for small square A (n,n) and B (n,m) (:func:`eliminate`); all NaN for a singular A (an exactly
    zero pivot), where no solution exists: a Newton iteration on it stops, and a compliance through A⁻¹ at a fold
    (S = 0) is NaN, rather than the control step raising."""
    X, ok = eliminate(A, B)
    if not ok:
        X[:, :] = np.nan
    return X


@njit(cache=True)
def largest_singular_value_3x3(C):
    """σ_max of a 3×3 matrix: sqrt of the largest eigenvalue of CᵀC by cyclic Jacobi rotations (NaN if C is not
    finite)."""
    for a in range(3):
        for b in range(3):
            if not np.isfinite(C[a, b]):
                return np.nan
    A = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            for k in range(3):
                A[a, b] += C[k, a] * C[k, b]
    for _sweep in range(30):
        off = A[0, 1] ** 2 + A[0, 2] ** 2 + A[1, 2] ** 2
        if off <= 1e-30 * (A[0, 0] ** 2 + A[1, 1] ** 2 + A[2, 2] ** 2) or off == 0.0:
            break
        for p, q in ((0, 1), (0, 2), (1, 2)):
            if A[p, q] == 0.0:
                continue
            theta = (A[q, q] - A[p, p]) / (2.0 * A[p, q])
            t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
            c = 1.0 / math.sqrt(t * t + 1.0)
            s = t * c
            for k in range(3):  # A ← Gᵀ A G
                akp = A[k, p]
                akq = A[k, q]
                A[k, p] = c * akp - s * akq
                A[k, q] = s * akp + c * akq
            for k in range(3):
                apk = A[p, k]
                aqk = A[q, k]
                A[p, k] = c * apk - s * aqk
                A[q, k] = s * apk + c * aqk
    lam = max(A[0, 0], A[1, 1], A[2, 2])
    return math.sqrt(max(lam, 0.0))


@njit(cache=True, inline="always")
def orthonormalise(Y, r0, lanes, M, Rn):
    """Pull the rotation stored row-major at rows r0:r0+9 of Y (rows, lanes) back onto SO(3), in every lane, with
    one Newton step of the polar decomposition, R ← R (3I − RᵀR)/2.  Unlike Gram–Schmidt it treats all axes alike,
    so it keeps the model's symmetry under a global rotation of the tip angles.  M (3, 3), Rn (9,) are scratch."""
    for lane in range(lanes):
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Y[r0 + 3 * k + a, lane] * Y[r0 + 3 * k + b, lane]
                M[a, b] = -0.5 * acc
            M[a, a] += 1.5
        for a in range(3):
            for b in range(3):
                acc = 0.0
                for k in range(3):
                    acc += Y[r0 + 3 * a + k, lane] * M[k, b]
                Rn[3 * a + b] = acc
        for i in range(9):
            Y[r0 + i, lane] = Rn[i]


@njit(cache=True)
def solve_spd(M, b):
    """x = M⁻¹ b (n,) for a small symmetric positive definite M (n, n), by Cholesky."""
    n = M.shape[0]
    Lc = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            acc = M[i, j]
            for k in range(j):
                acc -= Lc[i, k] * Lc[j, k]
            if i == j:
                Lc[i, i] = math.sqrt(acc) if acc > 0.0 else 1e-300
            else:
                Lc[i, j] = acc / Lc[j, j]
    z = np.empty(n)
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc -= Lc[i, k] * z[k]
        z[i] = acc / Lc[i, i]
    x = np.empty(n)
    for i in range(n - 1, -1, -1):
        acc = z[i]
        for k in range(i + 1, n):
            acc -= Lc[k, i] * x[k]
        x[i] = acc / Lc[i, i]
    return x
