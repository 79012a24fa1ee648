"""Square-root form of a linearisation: its rows replaced by as many as it has columns, with the
same normal equations (a QR of the rows, or a Cholesky factor of their Gram matrix)."""

from __future__ import annotations

from typing import cast

import numpy as np


def square_root_form(*rows: np.ndarray) -> tuple:
    """The same linearisation ``rows`` (H_k, H_k1[, H_b], error) in as many rows as columns
    (41, or 41 + 2 K): ``[H_k H_k1 (H_b) error] = Q R`` (R square, upper triangular) and ``R``'s
    column blocks replace them. The normal equations are the same, so iSAM2's step is, to
    round-off, and so is the cost (``|r|^2 = |error|^2``); what changes is what iSAM2 pays to
    re-eliminate the factor, which it does every update while its knot is in the affected part
    of the window."""
    A = np.concatenate([*rows[:-1], rows[-1][:, None]], axis=1)
    n = A.shape[1]
    if len(A) < n:   # fewer rows than columns: pad with zero rows
        A = np.vstack([A, np.zeros((n - len(A), n))])
    R = cast(np.ndarray, np.linalg.qr(A, mode="r"))   # numpy's stubs type every mode as (Q, R); "r" returns R
    edges = np.cumsum([0] + [H.shape[1] for H in rows[:-1]])
    return tuple(R[:, a:b] for a, b in zip(edges[:-1], edges[1:])) + (R[:, -1],)


def square_root_of_gram(G: np.ndarray, rows, keys: list[slice]) -> list[tuple]:
    """:func:`square_root_form` of several intervals from their augmented Gram matrices ``G``
    (S, n, n) by Cholesky (``R = chol(G)^T``, what GTSAM's Cholesky elimination forms itself),
    cut into the column blocks ``keys`` and the error; an interval whose Gram matrix is not
    positive definite (rank-deficient rows, or an exact fit) by the QR of its ``rows(i)`` instead.

    A column no row touches (the offsets of a keypoint the frame does not see) has a zero
    diagonal: it gets a 1 there, and the unit row that then comes out of the factor is zeroed,
    which leaves ``R^T R = G`` exact (zero rows and columns of a PSD matrix split off)."""
    absent = np.nonzero(np.diagonal(G, axis1=1, axis2=2) == 0.0)
    if len(absent[0]):
        G = G.copy()
        G[absent[0], absent[1], absent[1]] = 1.0

    def factors(G: np.ndarray) -> np.ndarray | None:
        try:
            return np.swapaxes(np.linalg.cholesky(G), 1, 2)
        except np.linalg.LinAlgError:
            return None

    R, singular = factors(G), []
    if R is None:
        # With the offsets free an interval's rows hardly fix a posture shift both its knots
        # share (each keypoint matched by its own offset, the stylus leaving the arm's
        # redundancy): every Gram matrix is near-singular, and the window's newest (its later
        # knot still at the motion model's guess) was the only singular one in the failed
        # batches seen. The others batched, that one alone, before one at a time.
        R = np.empty_like(G)
        rest = factors(G[:-1]) if len(G) > 1 else None
        if rest is not None:
            R[:-1] = rest
        for i in range(len(G) - 1 if rest is not None else 0, len(G)):
            try:
                R[i] = np.linalg.cholesky(G[i]).T
            except np.linalg.LinAlgError:
                singular.append(i)
    R[absent[0], absent[1], :] = 0.0
    out = list(zip(*(R[:, :, key] for key in keys), R[:, :, -1]))
    for i in singular:
        out[i] = square_root_form(*rows(i))
    return out


__all__ = ["square_root_form", "square_root_of_gram"]
