"""A literal, slow implementation of the paper's Algorithms 1 and 2, kept as a test oracle.

Algorithm 1 sorts the rows of the augmented Jacobian by decreasing weight (stable sort),
Algorithm 2 orthonormalises them in that order by Gram-Schmidt, accepting a row when its
residual exceeds a tolerance; then ``P = I - B^T diag(a_sel) B`` with only the accepted
rows (``r x n``, not padded). The tolerance here is relative to the row's norm (the
paper's absolute 1e-9 made ``P`` depend on the scaling of rows).
"""

from __future__ import annotations

import numpy as np


def get_orth_basis(A: np.ndarray, eps: float) -> tuple[np.ndarray, list[int], int]:
    """Algorithm 2: rows of A orthonormalised in order; returns (B, origin, r)."""
    m, n = A.shape
    B = np.zeros((n, n))
    origin: list[int] = []
    i = 0
    for k in range(m):
        if i >= n:
            break
        row_norm = float(np.linalg.norm(A[k]))
        if row_norm == 0.0:
            continue
        b = A[k].astype(float).copy()
        for _ in range(2):  # classical MGS, repeated once for numerical orthogonality
            for j in range(i):
                b = b - (b @ B[j]) * B[j]
        if np.linalg.norm(b) > eps * row_norm:
            B[i] = b / np.linalg.norm(b)
            origin.append(k)
            i += 1
    return B[:i], origin, i


def literal_projector(J: np.ndarray, weights: np.ndarray, eps: float = 1e-10) -> np.ndarray:
    """Algorithm 1 for one task."""
    n = J.shape[1]
    index = np.argsort(-np.asarray(weights, dtype=float), kind="stable")
    a_sorted = np.asarray(weights, dtype=float)[index]
    J_sorted = J[index]
    B, origin, _r = get_orth_basis(J_sorted, eps)
    a_sel = a_sorted[origin]
    return np.eye(n) - B.T @ np.diag(a_sel) @ B
