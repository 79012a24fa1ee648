"""The block-tridiagonal solve of the smoothers' Gauss-Newton systems.

Every residual of the smoothing problem touches at most two consecutive knots, so the normal
equations are block tridiagonal (one block per knot); :func:`block_tridiagonal_solve` solves
them by block cyclic reduction in batched numpy linear algebra (no Python loop over the knots).
"""

from __future__ import annotations

import numpy as np

SOLVE_CHUNK = 256
"""Odd blocks eliminated per batched step of :func:`block_tridiagonal_solve`."""


def block_tridiagonal_solve(D: np.ndarray, B: np.ndarray, b: np.ndarray, chunk: int | None = None,
                            shift: float = 0.0) -> np.ndarray:
    """Solve ``(H + shift I) x = b`` for a symmetric positive definite block-tridiagonal ``H``
    with diagonal blocks ``D`` (T, n, n) and upper blocks ``B`` (T-1, n, n) (``B[k] = H[k, k+1]``),
    for one right-hand side ``b`` (T, n) or several at once (T, n, r); ``D``, ``B`` and ``b`` are
    not modified.

    Block cyclic reduction: the odd blocks are eliminated (batched numpy linear algebra,
    ``chunk`` blocks at a time, default :data:`SOLVE_CHUNK`, so that every step's arrays stay
    in the cache: eliminating all of them at once streams the whole session's blocks through
    memory many times per level, and the solve grew faster than the session), which leaves a
    block-tridiagonal system half the size on the even blocks; log2(T) levels. The shift, and
    for an even T an identity block appended at the end (so that every odd block has two even
    neighbours), are applied chunk by chunk as the blocks are read, not to copies
    of the whole ``D`` and ``B`` (three passes over the session's blocks per solve). Raises
    ``numpy.linalg.LinAlgError`` when ``H + shift I`` is not positive definite (a pivot block's
    Cholesky factorisation fails).
    """
    chunk = SOLVE_CHUNK if chunk is None else chunk
    if chunk < 1:
        raise ValueError(f"chunk must be positive, got {chunk}")
    if b.ndim == 2:
        return block_tridiagonal_solve(D, B, b[..., None], chunk, shift)[..., 0]
    T, n, r = b.shape
    eye, diag = np.eye(n), np.arange(n)
    if T <= 2:
        A = np.zeros((T * n, T * n))
        for k in range(T):
            A[k * n:(k + 1) * n, k * n:(k + 1) * n] = D[k]
        if T == 2:
            A[:n, n:], A[n:, :n] = B[0], B[0].T
        if shift:
            A[np.arange(T * n), np.arange(T * n)] += shift
        L = np.linalg.cholesky(A)
        return np.linalg.solve(L.T, np.linalg.solve(L, b.reshape(T * n, r))).reshape(T, n, r)
    pad = T % 2 == 0
    m = (T + pad) // 2                    # odd blocks 2j+1, j < m; even blocks 2j, j <= m (with the pad)
    W = np.empty((m, n, 2 * n + r))
    De, be, Be = np.empty((m + 1, n, n)), np.empty((m + 1, n, r)), np.empty((m, n, n))

    def even(lo: int, hi: int) -> None:
        """Even blocks lo .. hi-1 of the (shifted) system, before any elimination into them."""
        real = min(hi, m + 1 - pad)
        De[lo:real], be[lo:real] = D[2 * lo:2 * real:2], b[2 * lo:2 * real:2]
        if shift:
            De[lo:real, diag, diag] += shift
        if pad and hi == m + 1:
            De[m], be[m] = eye, 0.0

    even(0, 1)
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        even(s + 1, e + 1)
        Do, bo = D[2 * s + 1:2 * e + 1:2], b[2 * s + 1:2 * e + 1:2]
        Bl, Br = B[2 * s:2 * e:2], B[2 * s + 1:2 * e + 1:2]       # Bl = H[2j, 2j+1], Br = H[2j+1, 2j+2]
        if len(Br) < e - s:                                      # the pad's: no coupling
            Br = np.concatenate([Br, np.zeros((1, n, n))])
        if shift:
            Do = Do.copy()
            Do[:, diag, diag] += shift
        np.linalg.cholesky(Do)                                   # positive definiteness of the pivots
        Wc = W[s:e] = np.linalg.inv(Do) @ np.concatenate([np.swapaxes(Bl, 1, 2), Br, bo], axis=2)
        Wl, Wr, wb = Wc[..., :n], Wc[..., n:2 * n], Wc[..., 2 * n:]
        BrT = np.swapaxes(Br, 1, 2)
        De[s:e] -= Bl @ Wl
        be[s:e] -= Bl @ wb
        De[s + 1:e + 1] -= BrT @ Wr
        be[s + 1:e + 1] -= BrT @ wb
        Be[s:e] = -(Bl @ Wr)
    xe = block_tridiagonal_solve(De, Be, be, chunk)
    x = np.empty((2 * m + 1, n, r))
    x[0::2] = xe
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        Wc = W[s:e]
        x[2 * s + 1:2 * e + 1:2] = Wc[..., 2 * n:] - Wc[..., :n] @ xe[s:e] - Wc[..., n:2 * n] @ xe[s + 1:e + 1]
    return x[:T]


def unknowns_covariance(blocks, fixed: np.ndarray | None = None) -> np.ndarray:
    """The Gauss-Newton (Laplace) covariance of the unknowns that border a block-tridiagonal
    system (an arrow: the NLP's session-wide unknowns), from its blocks ``(D, B, H_xU, H_UU)``
    (:func:`solvers.nlp.hessian.gauss_newton_hessian`): the inverse of their Schur complement
    ``H_UU - H_Ux H_xx^-1 H_xU`` (the trajectory marginalised, by block-tridiagonal solves).
    ``fixed`` (bool per unknown): unknowns held by their bounds (e.g. the offsets of hidden
    keypoints), conditioned on rather than marginalised; their rows and columns are zero.
    Raises ``numpy.linalg.LinAlgError`` when the matrix is not positive definite."""
    D, B, HxG, HGG = blocks
    Y = block_tridiagonal_solve(D, B, HxG)
    S = HGG - np.einsum("tiu,tiv->uv", HxG, Y)
    free = np.ones(len(S), dtype=bool) if fixed is None else ~np.asarray(fixed, dtype=bool)
    S = S[np.ix_(free, free)]
    np.linalg.cholesky(S)
    covariance = np.zeros((len(free), len(free)))
    covariance[np.ix_(free, free)] = np.linalg.inv(S)
    return covariance


def block_tridiagonal_selected_inverse(D: np.ndarray, B: np.ndarray, shift: float = 0.0
                                       ) -> tuple[np.ndarray, np.ndarray]:
    """The blocks of ``(H + shift I)^-1`` on the tridiagonal band, for ``H`` as in
    :func:`block_tridiagonal_solve`: the diagonal blocks ``Sigma[k]`` (T, n, n) and the upper
    ones ``C[k] = Sigma[k, k+1]`` (T-1, n, n), the Laplace posterior's marginal and lag-one
    covariances of the knots.

    The forward Schur complements ``S_k = D_k - B_{k-1}^T S_{k-1}^-1 B_{k-1}``, then backwards
    ``C_k = -S_k^-1 B_k Sigma_{k+1}`` and ``Sigma_k = S_k^-1 - C_k B_k^T S_k^-1`` (the
    Rauch-Tung-Striebel recursion written on the information matrix). Raises
    ``numpy.linalg.LinAlgError`` when ``H + shift I`` is not positive definite."""
    T, n = D.shape[0], D.shape[1]
    eye = np.eye(n)
    S_inv = np.empty_like(D)
    S = D[0] + shift * eye
    for k in range(T):
        if k:
            S = D[k] + shift * eye - B[k - 1].T @ S_inv[k - 1] @ B[k - 1]
        L = np.linalg.cholesky(0.5 * (S + S.T))
        L_inv = np.linalg.inv(L)
        S_inv[k] = L_inv.T @ L_inv
    Sigma = np.empty_like(D)
    C = np.empty((max(T - 1, 0), n, n))
    Sigma[-1] = S_inv[-1]
    for k in range(T - 2, -1, -1):
        C[k] = -S_inv[k] @ B[k] @ Sigma[k + 1]
        Sigma[k] = S_inv[k] - C[k] @ B[k].T @ S_inv[k]
        Sigma[k] = 0.5 * (Sigma[k] + Sigma[k].T)
    return Sigma, C


SELECTED_INVERSE_SHIFTS = (0.0, 1e-9, 1e-7, 1e-5)
"""The shifts :func:`selected_inverse_or_shifted` tries, as fractions of the mean diagonal."""


def selected_inverse_or_shifted(D: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`block_tridiagonal_selected_inverse` of ``H``, or, when ``H`` is not numerically
    definite (a direction that the data and the priors leave flat), of ``H + shift I`` with the
    smallest of :data:`SELECTED_INVERSE_SHIFTS` (times the mean of ``H``'s diagonal) that is;
    returns the band and the absolute shift used. Raises ``numpy.linalg.LinAlgError`` when
    none is."""
    scale = float(np.mean(np.abs(np.diagonal(D, axis1=1, axis2=2))))
    for shift in SELECTED_INVERSE_SHIFTS:
        try:
            Sigma, C = block_tridiagonal_selected_inverse(D, B, shift * scale)
            return Sigma, C, shift * scale
        except np.linalg.LinAlgError:
            continue
    raise np.linalg.LinAlgError("the smoother's information matrix is not positive definite even when shifted")
