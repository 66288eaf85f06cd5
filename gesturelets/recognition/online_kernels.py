"""The online detector's per-frame arithmetic, compiled (numba): canonical joints from a pose, the
push of a track's frame into its descriptor ring (forward fill, scale, fall-backs), the window's
weighted descriptor and its soft-assigned word-table terms, for all tracks of a frame in one call.

Why compiled: the per-frame work is a few hundred floating-point operations on arrays of 15 joints,
and in numpy each of its ~40 calls costs more than its arithmetic. The same steps in numpy
(:meth:`.online._Rings.push_numpy`) serve the descriptor forms these kernels do not implement. The
operations are the batch ones, in the batch order:

* positions, scale and fall-backs in plain IEEE double arithmetic, nothing fused (as numpy's
  elementwise ufuncs and Python floats do them);
* the derivative kernels as a sequence of fused multiply-adds over the five window frames, which is
  how numpy's ``matmul`` (through OpenBLAS) computes ``DERIVATIVE_KERNELS @ window``; so the
  descriptors are the batch ones bit for bit on this kind of CPU, and equal to float32 rounding on any;
* the word distances in float32 like the batch product (the summation order differs, so scores agree
  to float32 rounding, as they already did between one row and many).

Functions write into caller-owned buffers."""
from __future__ import annotations

import numpy as np
from numba import njit

# canonical joints (numba reads these globals as constants when it compiles)
from gesturelets.recognition.descriptor import (HEAD, HIP, L_ANKLE, L_HIP, L_SHOULDER, NECK, POSTURE_CLIP, POSTURE_P_INDEX,
                                                R_ANKLE, R_HIP, R_SHOULDER)

_P_NECK, _P_LS, _P_RS = POSTURE_P_INDEX

__all__ = ["canonical_into", "pose_frame", "posture_terms", "scored_terms", "soft_terms", "track_frame", "track_push"]


@njit(cache=True, nogil=True)
def canonical_into(poses, take, out):
    """``poses`` (n, J·C) float64 flat poses -> ``out`` (n, 15, C - 1): per canonical joint the mean of
    its two source joints' coordinates (``take``: their flat indices, then those of their scores),
    NaN where a source's score is not positive."""
    n = poses.shape[0]
    h = take.shape[0] // 2  # coordinates of both sources
    half = h // 2
    D = out.shape[2]
    for i in range(n):
        p = poses[i]
        for k in range(half):
            a = p[take[k]] if p[take[h + k]] > 0 else np.nan
            b = p[take[half + k]] if p[take[h + half + k]] > 0 else np.nan
            out[i, k // D, k % D] = (a + b) * 0.5


@njit(cache=True, nogil=True, fastmath={"contract"})
def _derivatives(ring, slot, kernels, nq, inv_scale, raw, offset):
    """``raw[offset:]`` = both derivative kernels over the window ``ring[slot, :5, :nq]``, times
    ``inv_scale``: the k-sums as fused multiply-adds from 0 in frame order (BLAS's dgemm order)."""
    for r in range(2):
        base = offset + r * nq
        for k in range(nq):
            acc = 0.0
            for t in range(5):
                acc += kernels[r, t] * ring[slot, t, k]
            raw[base + k] = acc
        for k in range(nq):
            raw[base + k] *= inv_scale


@njit(cache=True, nogil=True)
def _dist(last, s, j, k):
    """Distance between joints ``j`` and ``k`` of slot ``s`` (NaN where either is unknown)."""
    t2 = 0.0
    for c in range(last.shape[2]):
        v = last[s, j, c] - last[s, k, c]
        t2 += v * v
    return np.sqrt(t2)


@njit(cache=True, nogil=True)
def track_push(can, slots, fid, last, count, ring, scale0, cand0, layout, consts, kernels, arm_joint,
               arm_shoulder, w, raw, out_d, out_fid, ok):
    """Push the canonical joints ``can`` (n, 15, D) of tracks ``slots`` (n,) at frame ``fid``: the
    operations of :meth:`.online._Rings.push_numpy` for one slot at a time, in its order.

    Per slot: ``last`` (cap, 15, D) the forward-filled joints; ``count`` the valid frames pushed
    (at most 3); ``ring`` (cap, 6, F) the last five valid frames and a scratch row, each
    ``[q (15·D) | scale | scale measurement | frame id]`` at the columns ``layout`` = (nq, scale
    column, measurement column, frame column, P width); ``scale0`` / ``cand0`` the scale state of a
    slot with no valid frame yet. ``consts`` = (a, 1 - a, the shoulder and hip-width ratios, the
    height ratio: 0 for the torso scale).

    The scale measurement is the torso (neck to hip centre), else the shoulder width, else the hip
    width, times their ratio; with the height scale, the head to the mid-ankle over the height ratio
    where the head and both ankles are seen in this frame; a never-seen joint sits on the hip centre (the mean of the known joints
    while the hip centre has never been seen). ``ok[i]`` is set for a slot whose frame two pushes back
    now has its window: ``out_d[i]`` gets that frame's weighted descriptor (``w``; P, both
    derivatives, the arm block at ``arm_joint`` less ``arm_shoulder``), ``out_fid[i]`` its frame id.
    ``raw`` is scratch of the descriptor's width."""
    nq, scol, ccol, fcol, npos = layout[0], layout[1], layout[2], layout[3], layout[4]
    a, b, shoulder_ratio, hips_ratio, height_ratio = consts[0], consts[1], consts[2], consts[3], consts[4]
    D = can.shape[2]
    n_arm = arm_joint.shape[0]
    F = ring.shape[2]
    for i in range(can.shape[0]):
        s = slots[i]
        ok[i] = False
        for j in range(15):
            if can[i, j, 0] == can[i, j, 0]:
                for c in range(D):
                    last[s, j, c] = can[i, j, c]
        # the scale measurement, as descriptor.scale_measurement
        m = _dist(last, s, NECK, HIP)
        if m != m:
            m = _dist(last, s, L_SHOULDER, R_SHOULDER) * shoulder_ratio
            if m != m:
                m = _dist(last, s, L_HIP, R_HIP) * hips_ratio
        if not m > 1e-9:
            m = np.nan
        if height_ratio > 0.0 and can[i, HEAD, 0] == can[i, HEAD, 0] and can[i, L_ANKLE, 0] == can[i, L_ANKLE, 0] \
                and can[i, R_ANKLE, 0] == can[i, R_ANKLE, 0]:
            t2 = 0.0
            for c in range(D):
                v = last[s, HEAD, c] - 0.5 * (last[s, L_ANKLE, c] + last[s, R_ANKLE, c])
                t2 += v * v
            h = np.sqrt(t2) / height_ratio
            if h > 1e-9:
                m = h
        c0 = count[s]
        cand = ring[s, 4, ccol] if c0 > 0 else cand0[s]
        sc = ring[s, 4, scol] if c0 > 0 else scale0[s]
        if m == m:
            cand = m
        if sc != sc:
            sc = cand
        sc = a * cand + b * sc
        cand0[s] = cand
        scale0[s] = sc
        # the hip centre never-seen joints sit on, as descriptor.fill_unseen
        new = ring[s, 5]
        for c in range(D):
            h = last[s, HIP, c]
            if h != h:
                tot = 0.0
                known = 0
                for j in range(15):
                    v = last[s, j, 0]
                    if v == v:
                        known += 1
                        tot += last[s, j, c]
                h = tot / max(known, 1) if known > 0 else np.nan
            new[HIP * D + c] = h
        if sc != sc or new[HIP * D] != new[HIP * D]:
            continue  # no valid frame yet
        for j in range(14):
            for c in range(D):
                v = last[s, j, c]
                new[j * D + c] = 0.0 if v != v else v - new[HIP * D + c]
        new[scol] = sc
        new[ccol] = cand
        new[fcol] = fid
        for t in range(5):
            src = 5 if c0 == 0 else t + 1  # a new track fills its whole ring with its first frame
            for k in range(F):
                ring[s, t, k] = ring[s, src, k]
        count[s] = min(c0 + 1, 3)
        if c0 + 1 < 3:
            continue  # the frame two back has no t+2 neighbour yet
        ok[i] = True
        sc = ring[s, 2, scol]
        for k in range(npos):
            raw[k] = ring[s, 2, k] / sc
        _derivatives(ring, s, kernels, nq, 1.0 / sc, raw, npos)
        off = npos + 2 * nq
        for k in range(n_arm):
            raw[off + k] = raw[arm_joint[k]] - raw[arm_shoulder[k]]
        for k in range(w.shape[0]):
            out_d[i, k] = np.float32(raw[k] * w[k])
        out_fid[i] = ring[s, 2, fcol]


@njit(cache=True, nogil=True, fastmath={"contract"})
def _distances(d, cm2, norms, dist):
    """``dist`` (n, K) = ``norms`` + ``d`` (n, width) · ``cm2`` (float32; ``cm2`` is -2 x the word
    centres, (width, K)). The product is bound by reading ``cm2``: it is read once for all rows, four
    of its rows per pass."""
    n, W = d.shape
    K = dist.shape[1]
    for i in range(n):
        for j in range(K):
            dist[i, j] = norms[j]
    k = 0
    while k + 4 <= W:
        r0, r1, r2, r3 = cm2[k], cm2[k + 1], cm2[k + 2], cm2[k + 3]
        for i in range(n):
            x0, x1, x2, x3 = d[i, k], d[i, k + 1], d[i, k + 2], d[i, k + 3]
            di = dist[i]
            for j in range(K):
                di[j] += x0 * r0[j] + x1 * r1[j] + x2 * r2[j] + x3 * r3[j]
        k += 4
    while k < W:
        r = cm2[k]
        for i in range(n):
            x = d[i, k]
            di = dist[i]
            for j in range(K):
                di[j] += x * r[j]
        k += 1


@njit(cache=True, nogil=True)
def _nearest(dist, idx, near):
    """The ``len(idx)`` smallest entries of ``dist`` into ``near``, ascending, their indices into
    ``idx``: one pass with an insertion into the short sorted list (ties keep the lower index first,
    as successive ``argmin`` do)."""
    m = idx.shape[0]
    for j in range(m):
        near[j] = np.inf
        idx[j] = 0
    worst = np.inf
    for k in range(dist.shape[0]):
        v = dist[k]
        if v < worst:
            p = m - 1
            while p > 0 and v < near[p - 1]:
                near[p] = near[p - 1]
                idx[p] = idx[p - 1]
                p -= 1
            near[p] = v
            idx[p] = k
            worst = near[m - 1]


@njit(cache=True, nogil=True)
def soft_terms(d, cm2, norms, two_sigma2, table, dist, idx, out):
    """Soft-assigned word-table terms of descriptors ``d`` (n, width) float32 into ``out[:, :CL]``:
    the ``len(idx)`` nearest words, weighted ``exp(-(d²_j - d²_nearest) / 2σ²)`` and normalised (as
    :meth:`~.codebook.Codebook.soft_weights`). ``dist`` (rows, K) float32 and ``idx`` (m,) int64 are
    scratch (``dist`` is replaced for the call when it has fewer rows than ``d``)."""
    CL = table.shape[1]
    m = idx.shape[0]
    near = np.empty(m)
    n = d.shape[0]
    if dist.shape[0] < n:
        dist = np.empty((n, dist.shape[1]), dtype=np.float32)
    _distances(d, cm2, norms, dist[:n])
    for i in range(n):
        _nearest(dist[i], idx, near)
        for c in range(CL):
            out[i, c] = 0.0
        _add_soft(near, idx, two_sigma2, table, out[i])


@njit(cache=True, nogil=True)
def _add_soft(near, idx, two_sigma2, table, out):
    """Add to ``out[:CL]`` the rows ``idx`` of ``table`` weighted by the soft weights of their squared
    distances ``near`` (ascending; overwritten): ``exp(-(d²_j - d²_nearest) / 2σ²)``, normalised."""
    m = idx.shape[0]
    CL = table.shape[1]
    v0 = near[0]
    tot = 0.0
    for j in range(m):
        near[j] = np.exp((v0 - near[j]) / two_sigma2)
        tot += near[j]
    for j in range(m):
        wj = np.float32(near[j] / tot)
        row = table[idx[j]]
        for c in range(CL):
            out[c] += wj * row[c]


@njit(cache=True, nogil=True)
def posture_terms(d, centres, two_sigma2, table, dist, idx, rows):
    """Add the posture words' terms of descriptors ``d`` (n, width) float32 to ``rows[:, :CL]``: their
    posture features (:func:`~.descriptor.posture`, in float32 like it), their squared distances to
    the posture ``centres`` (K, dim) by differences (as :meth:`~.codebook.Codebook.nearest` in so few
    dimensions) into the scratch ``dist`` (K,), and the soft-assigned rows of ``table`` (the posture
    words' rows of the word table, already times the posture weight) over the ``len(idx)`` nearest."""
    n = d.shape[0]
    K, dim = centres.shape
    near = np.empty(idx.shape[0])
    lim = np.float32(POSTURE_CLIP)
    zero = np.float32(0.0)
    p = np.empty(dim, dtype=np.float32)
    for i in range(n):
        w2 = zero
        for k in range(dim):
            a = d[i, _P_LS * dim + k] - d[i, _P_RS * dim + k]
            w2 += a * a
        width = np.sqrt(w2)
        for k in range(dim):
            v = d[i, _P_NECK * dim + k] / width if width > zero else zero
            p[k] = min(max(v, -lim), lim)
        for j in range(K):
            t = zero
            for k in range(dim):
                e = p[k] - centres[j, k]
                t += e * e
            dist[j] = t
        _nearest(dist, idx, near)
        _add_soft(near, idx, two_sigma2, table, rows[i])


@njit(cache=True, nogil=True)
def scored_terms(d, cm2, norms, two_sigma2, table, dist, idx, pcentres, ptwo_sigma2, ptable, pdist, pidx, out):
    """:func:`soft_terms` of the main words, then :func:`posture_terms` added (``pcentres`` (K, dim): the
    posture words; none, K = 0, for a model without them)."""
    soft_terms(d, cm2, norms, two_sigma2, table, dist, idx, out)
    if pcentres.shape[0]:
        posture_terms(d, pcentres, ptwo_sigma2, ptable, pdist, pidx, out)


@njit(cache=True, nogil=True)
def track_frame(can, slots, fid, last, count, ring, scale0, cand0, layout, consts, kernels, arm_joint, arm_shoulder,
                w, raw, out_d, out_fid, ok, cm2, norms, two_sigma2, table, dist, idx, pcentres, ptwo_sigma2, ptable,
                pdist, pidx, rows):
    """One frame of tracks in one call: :func:`track_push` of their canonical joints ``can``, then
    :func:`scored_terms` of the descriptors that are ready, which are moved to the front of ``out_d``
    / ``out_fid`` (their terms in ``rows``). Returns how many are ready."""
    track_push(can, slots, fid, last, count, ring, scale0, cand0, layout, consts, kernels, arm_joint, arm_shoulder,
               w, raw, out_d, out_fid, ok)
    k = 0
    for i in range(slots.shape[0]):
        if ok[i]:
            if k != i:
                out_d[k] = out_d[i]
                out_fid[k] = out_fid[i]
            k += 1
    scored_terms(out_d[:k], cm2, norms, two_sigma2, table, dist, idx, pcentres, ptwo_sigma2, ptable, pdist, pidx, rows)
    return k


@njit(cache=True, nogil=True)
def pose_frame(poses, take, can, slots, fid, last, count, ring, scale0, cand0, layout, consts, kernels, arm_joint,
               arm_shoulder, w, raw, out_d, out_fid, ok, cm2, norms, two_sigma2, table, dist, idx, pcentres,
               ptwo_sigma2, ptable, pdist, pidx, rows):
    """:func:`track_frame` from the raw flat poses (:func:`canonical_into` first, into ``can``)."""
    canonical_into(poses, take, can)
    return track_frame(can, slots, fid, last, count, ring, scale0, cand0, layout, consts, kernels, arm_joint,
                       arm_shoulder, w, raw, out_d, out_fid, ok, cm2, norms, two_sigma2, table, dist, idx, pcentres,
                       ptwo_sigma2, ptable, pdist, pidx, rows)
