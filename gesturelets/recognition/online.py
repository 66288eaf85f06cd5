"""The online detector: one ``update`` per frame for every tracked person, gesture events out.

Per track and class the state is O(1): the running maximum-subarray sum (Kadane) of the class's
frame scores, where that run started, its peak so far and where, whether it has crossed the class
threshold ("armed") and for how many frames the score has been negative since.

* the descriptor is computed incrementally for the frame two steps back (the centred 5-frame window
  needs frames t-2..t+2), so ``emitted >= end + 1``. Each track keeps a ring of its last five valid
  frames (hip-centred joints, scale, frame id) in :class:`_Rings`; the window's centre frame gets
  :func:`~.descriptor.window_features`, then the block weights: the values are the batch
  descriptor's. One state, two ways to advance it: the usual descriptor (weighted blocks, no joint
  angles, the torso or the height as scale) goes through the compiled kernels (:mod:`.online_kernels`: pose to
  canonical joints, the ring, the descriptor, its nearest words and their soft-weighted word-table
  terms in one call for all the frame's tracks), because per-call numpy overhead was most of the
  cost; the other forms, which the kernels do not implement, through numpy built from the batch
  functions of :mod:`.descriptor` (:meth:`_Rings.push_numpy`);
* the Kadane state of a track is a few short Python lists: with a handful of classes plain float
  arithmetic costs less than a numpy call, and it is the same IEEE double arithmetic;
* ``vanilla`` emits when the run crosses the threshold; ``neutral`` / ``generated`` arm then and emit
  once the score has been negative ``negative_wait`` frames (or the run collapses, or the track
  ends), with ``end`` extended to the run's peak — the end of the gesture;
* a detection resets every class of that person; the neutral class resets them without an event;
* the run of frames that scored a gesture is its most typical stretch, not all of it (the frames
  where the arm rises and falls look like standing still); each class widens its event by learned
  fractions of the run's length (``extend``, see :func:`~.tuning.tune_detector`): backwards
  at once, forwards by holding the event until that frame has been seen;
* the probability is the logistic model on the detected segment's histogram, kept as cumulative
  sums so the segment's mean needs no history.

:meth:`BagOfGesturelets.detect` runs the same :class:`DetectionCore` over batch scores; tests check
that both give the same detections, the same descriptors and the same per-frame scores.
"""
from __future__ import annotations

import threading
from dataclasses import asdict, dataclass
from itertools import compress
from operator import add, ge, not_

import numpy as np

from gesturelets.recognition.descriptor import (DERIVATIVE_KERNELS, HEIGHT_RATIO, HIP, HIPS_RATIO, N_ANGLES, SHOULDER_RATIO,
                                                arm_indices, canonical_coords, canonical_sources, fill_unseen,
                                                hip_centred, joint_angles, scale_measurement, weight_vector,
                                                window_features)
from gesturelets.recognition.frame_rate import FrameRateAdapter
from gesturelets.recognition.model_io import estimator_of
from gesturelets.skeletons.joints import get_joint_set
from gesturelets.recognition.online_kernels import canonical_into, pose_frame, scored_terms, track_frame

__all__ = ["ADAPTER_HISTORY", "Detection", "DetectionCore", "OnlineDetector", "warm_up", "warm_up_in_background", "warming_up", "widen"]


#: source frames each track's frame-rate adapter remembers to map events back (20 s at 30 fps; an
#: event that starts earlier starts at the oldest of them)
ADAPTER_HISTORY = 600


@dataclass
class Detection:
    track: int
    label: str
    start: int   # first frame of the gesture
    end: int     # first frame after the gesture (exclusive, like segments)
    emitted: int  # frame at which the detector fired (observational latency = emitted - end)
    score: float
    probability: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["track"] = int(d["track"])
        d["start"], d["end"], d["emitted"] = int(self.start), int(self.end), int(self.emitted)
        d["score"] = round(float(self.score), 4)
        d["probability"] = round(float(self.probability), 4)
        return d



def widen(start, end, lead, tail):
    """An event's frames ``[start, end)`` widened by ``lead`` / ``tail`` times its length (rounded
    half up); scalars or numpy arrays (the detector tuning widens all its events at once)."""
    n = np.subtract(end, start)
    return (np.subtract(start, np.floor(np.multiply(lead, n) + 0.5).astype(np.int64)),
            np.add(end, np.floor(np.multiply(tail, n) + 0.5).astype(np.int64)))


class DetectionCore:
    """The per-(slot, class) Kadane state machine. Events are tuples
    ``(slot, class, start, end, emitted, score, probability)``.

    The state of a slot is a handful of short Python lists (one entry per class): with a few
    classes, plain float arithmetic on them costs a fraction of what even one numpy call does
    per frame, and it is the same IEEE double arithmetic. A slot with nothing armed or held and
    no class crossing its threshold (most frames) only moves its running sums."""

    def __init__(self, thresholds, lr_bias, lr_index, wait: int, fire_at_crossing: bool,
                 neutral_index: int = -1, emit_neutral: bool = False, capacity: int = 8, extend=None):
        self.theta = np.asarray(thresholds, dtype=np.float64)
        self.C = len(self.theta)
        self._theta = self.theta.tolist()
        self._ratio_den = np.maximum(self.theta, 1e-12).tolist()
        self.lr_bias = np.asarray(lr_bias, dtype=np.float64)
        self.L = len(self.lr_bias)
        self.lr_index = np.asarray(lr_index, dtype=np.int64)
        self.wait = int(wait)
        self.fire_at_crossing = bool(fire_at_crossing)
        self.neutral_index = int(neutral_index)
        self.emit_neutral = emit_neutral
        ext = np.zeros((self.C, 2)) if extend is None else np.asarray(extend, dtype=np.float64)
        if ext.shape != (self.C, 2) or not np.isfinite(ext).all() or (ext < 0).any():
            raise ValueError(f"extend must be ({self.C}, 2) non-negative fractions, got {ext.shape}")
        self._lead, self._tail = ext[:, 0].tolist(), ext[:, 1].tolist()
        self._pending: dict = {}  # slot -> events widened past the frames seen so far, oldest first
        # after an event, its class may not re-arm until its score has been negative for
        # hold_frames consecutive frames
        self.hold_frames = max(3, self.wait)
        self._zero_snap = (0.0,) * (self.L + 1)
        self.capacity = 0
        self.R: list = []      # running max-subarray sum per class
        self.S: list = []      # frame where that run started
        self.Rmax: list = []   # peak of the run since it armed
        self.E: list = []      # frame of that peak
        self.armed: list = []
        self.neg: list = []    # consecutive negative scores since the peak
        self.hold: list = []   # -1: not holding, else the count of negative scores so far
        self.first: list = []  # the slot's first frame id (no event starts before it)
        self.cum: list = []    # cumulative probability terms | number of steps
        self.snapS: list = []  # cum just before the run started, per class
        self.snapE: list = []  # cum at the peak, per class
        self._held: list = []  # classes holding, per slot
        self._busy: set[int] = set()  # slots with a class armed or held
        self.grow(capacity)

    @classmethod
    def from_estimator(cls, est, capacity: int = 8, emit_neutral: bool = False) -> "DetectionCore":
        lr_index = [list(est.lr_classes_).index(c) for c in est.classes_]
        return cls(est.thresholds_, est.c_, lr_index, est.negative_wait_, est.negative_wait_ <= 0,
                   est.neutral_index_, emit_neutral, capacity, getattr(est, "extend_", None))

    def grow(self, cap: int):
        n = self.capacity
        for _ in range(max(0, cap - n)):
            for name in ("R", "S", "Rmax", "E", "armed", "neg", "hold", "first", "cum", "snapS", "snapE", "_held"):
                getattr(self, name).append(None)
        self.capacity = max(cap, n)
        self.reset_slots(range(n, self.capacity))

    def reset_slots(self, slots):
        C = self.C
        z = self._zero_snap
        for s in np.atleast_1d(np.asarray(list(slots) if isinstance(slots, range) else slots)).tolist():
            self.R[s] = [0.0] * C
            self.S[s] = [0] * C
            self.Rmax[s] = [0.0] * C
            self.E[s] = [0] * C
            self.armed[s] = [False] * C
            self.neg[s] = [0] * C
            self.hold[s] = [-1] * C
            self.first[s] = None
            self._pending.pop(s, None)
            self.cum[s] = list(z)
            self.snapS[s] = [z] * C
            self.snapE[s] = [z] * C
            self._held[s] = []
            self._busy.discard(s)

    def _event(self, slot, c, emitted) -> tuple:
        d = np.asarray(self.snapE[slot][c]) - np.asarray(self.snapS[slot][c])
        mean = d[:-1] / max(d[-1], 1.0)
        z = mean + self.lr_bias
        z = z - z.max()
        p = np.exp(z)
        prob = float(p[self.lr_index[c]] / p.sum())
        a, b = map(int, widen(int(self.S[slot][c]), int(self.E[slot][c]) + 1, self._lead[c], self._tail[c]))
        first = self.first[slot]
        return (int(slot), int(c), a if first is None else max(a, first), b, int(emitted),
                float(self.Rmax[slot][c]), prob)

    def _emit(self, event: tuple, events: list, fid: int, emitted):
        """Emit ``event`` now if its end has been seen (descriptor frame ``fid``), else hold it."""
        if event[3] - 1 <= fid:
            events.append(event[:4] + (int(emitted),) + event[5:])
        else:
            self._pending.setdefault(event[0], []).append(event)

    def _release(self, slot: int, fid: int, emitted, events: list, last: bool = False):
        """Emit the held events of ``slot`` whose end frame has been reached (all of them, ``last``,
        with their end cut to the slot's last frame)."""
        held = self._pending[slot]
        while held and (last or held[0][3] - 1 <= fid):
            e = held.pop(0)
            events.append(e[:3] + (min(e[3], fid + 1), int(emitted)) + e[5:])
        if not held:
            del self._pending[slot]

    def _clear(self, slot):
        C = self.C
        self.R[slot] = [0.0] * C
        self.Rmax[slot] = [0.0] * C
        self.armed[slot] = [False] * C
        self.neg[slot] = [0] * C

    def step(self, slots: np.ndarray, fids: np.ndarray, s: np.ndarray, u: np.ndarray, emitted) -> list:
        """Advance ``slots`` by one frame: frame ids ``fids`` (n,), class scores ``s`` (n, C),
        probability terms ``u`` (n, L); ``emitted`` the current frame index."""
        u = np.asarray(u, dtype=np.float64)
        cu = np.concatenate([u, np.ones((len(u), 1))], axis=1)
        return self._step(np.asarray(slots).tolist(), np.asarray(fids).tolist(), np.asarray(s).tolist(),
                          cu.tolist(), emitted)

    def _step(self, slot_list: list, fids: list, srows: list, crows: list, emitted, bias=None) -> list:
        """:meth:`step` on lists: ``srows`` the class scores (plus ``bias`` when given: then each row
        may be longer, its first C entries count), ``crows`` the probability terms with a last entry
        1 (the step count)."""
        events: list = []
        busy = self._busy
        theta = self._theta
        hf = self.hold_frames
        Rs, cums = self.R, self.cum
        pending, first = self._pending, self.first
        for slot, fid, srow, crow in zip(slot_list, fids, srows, crows):
            if first[slot] is None:
                first[slot] = int(fid)
            if pending and slot in pending:
                self._release(slot, int(fid), emitted, events)
            if bias is not None:
                srow = list(map(add, srow, bias))
            R = Rs[slot]
            Rn = list(map(add, R, srow))
            cum0 = cums[slot]
            # a run starts where R was 0 (R >= 0 always: then Rn = s) and the score is positive
            if max(compress(srow, map(not_, R)), default=0.0) > 0.0:
                S, snapS = self.S[slot], self.snapS[slot]
                fid = int(fid)
                for c, (r, rn) in enumerate(zip(R, Rn)):
                    if r <= 0.0 < rn:
                        S[c] = fid
                        snapS[c] = cum0
            cum = cums[slot] = list(map(add, cum0, crow))
            if slot not in busy:
                if not any(map(ge, Rn, theta)):
                    # nothing armed, held or arming: only the running sums move (as np.maximum(Rn, 0))
                    Rs[slot] = [0.0 if rn < 0.0 else rn for rn in Rn]
                    continue
                held_done = False
            elif not any(self.armed[slot]):  # only holding (classes that fired lately): count them down
                hold = self.hold[slot]
                held = []
                for c in self._held[slot]:
                    h = hold[c] + 1 if srow[c] < 0.0 else 0
                    if h >= hf:
                        hold[c] = -1
                    else:
                        hold[c] = h
                        held.append(c)
                self._held[slot] = held
                # no class can arm when each one at its threshold is still held (a person standing
                # still after the neutral class fired: its run grows, its hold never runs out)
                if not any(rn >= t and h < 0 for rn, t, h in zip(Rn, theta, hold)):
                    self.R[slot] = [0.0 if rn < 0.0 else rn for rn in Rn]
                    if not held:
                        busy.discard(slot)
                    continue
                held_done = True
            else:
                held_done = False
            self._arm_and_fire(slot, int(fid), srow, Rn, cum, emitted, events, held_done)
            held = self._held[slot] = [c for c, h in enumerate(self.hold[slot]) if h >= 0]
            if held or any(self.armed[slot]):
                busy.add(slot)
            else:
                busy.discard(slot)
        return events

    def _arm_and_fire(self, slot, fid, srow, Rn, cum, emitted, events, held_done=False):
        C = self.C
        theta = self._theta
        hold = self.hold[slot]
        hf = self.hold_frames
        if not held_done:
            for c in range(C):
                h = hold[c]
                if h >= 0:
                    h = h + 1 if srow[c] < 0.0 else 0
                    hold[c] = -1 if h >= hf else h
        armed0 = self.armed[slot]
        arming = [not a and h < 0 and rn >= t for a, h, rn, t in zip(armed0, hold, Rn, theta)]
        armed = [a or g for a, g in zip(armed0, arming)]
        self.R[slot] = [0.0 if rn < 0.0 else rn for rn in Rn]
        if not any(armed):
            return
        Rmax, E, neg, snapE = self.Rmax[slot], self.E[slot], self.neg[slot], self.snapE[slot]
        for c in range(C):
            if armed[c]:
                if Rn[c] > Rmax[c]:  # a new peak: the gesture extends to here
                    Rmax[c] = Rn[c]
                    E[c] = fid
                    snapE[c] = cum
                    neg[c] = 0
                else:
                    neg[c] = neg[c] + 1 if srow[c] < 0.0 else 0
            else:
                neg[c] = 0
        self.armed[slot] = armed
        if self.fire_at_crossing:
            fire = arming
        else:
            wait = self.wait
            fire = [a and (k >= wait or rn <= 0.0) for a, k, rn in zip(armed, neg, Rn)]
        ni = self.neutral_index
        if ni >= 0:
            fire[ni] = arming[ni]  # neutral resets at once
        if not any(fire):
            return
        cs = [c for c in range(C) if fire[c]]
        if ni >= 0 and fire[ni]:
            # neutral ends whatever gesture was armed: emit that one, then reset
            g = [c for c in range(C) if armed[c] and c != ni]
            if g:
                cs = g
        den = self._ratio_den
        ratios = [Rmax[c] / den[c] for c in cs]
        c = cs[ratios.index(max(ratios))]
        if c != ni or self.emit_neutral:
            self._emit(self._event(slot, c, emitted), events, fid, emitted)
        self._clear(slot)
        self.hold[slot][c] = 0

    def finish(self, slot: int, emitted) -> list:
        """End of a track (``emitted`` its last frame): emit the held events and the best armed
        class (if any), ends cut to the last frame, and clear the slot."""
        slot = int(slot)
        armed = self.armed[slot]
        events = []
        if any(armed):
            cs = [c for c in range(self.C) if armed[c]]
            ratios = [self.Rmax[slot][c] / self._ratio_den[c] for c in cs]
            c = cs[ratios.index(max(ratios))]
            if c != self.neutral_index or self.emit_neutral:  # held behind the older held events
                self._pending.setdefault(slot, []).append(self._event(slot, c, emitted))
        if slot in self._pending:
            self._release(slot, int(emitted), emitted, events, last=True)
        self.reset_slots([slot])
        return events


class _Rings:
    """Incremental descriptors of many tracks (slots) at once, O(1) per frame and track.

    Per slot: the forward-filled canonical coordinates ``last`` (NaN for a joint never seen), a
    count of valid frames pushed (0, 1, 2 or more), and a ring of the last five valid frames plus a
    scratch frame, oldest first, each frame one row
    ``[q (15·D) | joint angles (9, when used) | scale | scale measurement | frame id]`` where ``q``
    is :func:`~.descriptor.hip_centred` of the filled joints. The scale and measurement of the
    newest frame are the slot's EMA state. :meth:`window` gives the descriptor of a window's centre
    frame (:func:`~.descriptor.window_features`).

    Two ways to push a frame into this one state (why: the module docstring): :meth:`push_compiled`
    for the usual descriptor (``compiled``: weighted blocks, torso or height scale), :meth:`push_numpy`
    for the other forms (joint angles, the paper's unit norm, capped blocks)."""

    def __init__(self, est, capacity: int = 8):
        cfg = est.descriptor_config_
        self.cfg = cfg
        self.a = float(cfg.scale_smoothing)
        self.b = 1.0 - self.a
        D = self.D = int(est.dim_)
        self.nq = 15 * D
        self.angles = bool(cfg.angles)
        self.acol = self.nq
        self.scol = self.nq + (N_ANGLES if self.angles else 0)
        self.ccol = self.scol + 1
        self.fcol = self.scol + 2
        self.F = self.scol + 3
        self.np = 14 * D  # the P block: every joint but the hip centre, which is the last one
        assert HIP == 14
        self.estimator = est
        weighted = est.normalisation == "rms" and not est.block_clip
        self.compiled = weighted and not self.angles
        if self.compiled:  # the weighted descriptor directly: the kept blocks in order, times w
            _, w = weight_vector(D, est.alpha, est.beta, est.gamma, est.normalisation, est.rms_,
                                 est.use_angles, est.arm_weight)
            self.width = len(w)
            self._layout = np.array([self.nq, self.scol, self.ccol, self.fcol, self.np], dtype=np.int64)
            self._consts = np.array([self.a, self.b, SHOULDER_RATIO, HIPS_RATIO,
                                     HEIGHT_RATIO if cfg.scale == "height" else 0.0])
            arm_j, arm_s = arm_indices(D) if est.arm_weight else ([], [])
            self._arm_j = np.asarray(arm_j, dtype=np.int64)
            self._arm_s = np.asarray(arm_s, dtype=np.int64)
            self._w64 = np.ascontiguousarray(w, dtype=np.float64)
            self._raw = np.empty(self.width)
            self._out: dict[int, tuple] = {}  # push_compiled's buffers per number of slots, made on first use
        self._alloc(capacity)

    def _alloc(self, cap: int):
        self.capacity = cap
        self.last = np.full((cap, 15, self.D), np.nan)
        self.count = np.zeros(cap, dtype=np.int64)
        self.ring = np.zeros((cap, 6, self.F))
        self.ring[:, :, self.scol:self.ccol + 1] = np.nan
        # scale state of slots with no valid frame yet (once a slot has one it lives in the ring)
        self.scale0 = np.full(cap, np.nan)
        self.cand0 = np.full(cap, np.nan)

    def grow(self, cap: int):
        names = ("last", "count", "ring", "scale0", "cand0")
        old = [getattr(self, n) for n in names]
        n = self.capacity
        self._alloc(cap)
        for name, o in zip(names, old):
            getattr(self, name)[:n] = o

    def reset_slot(self, slot: int):
        self.last[slot] = np.nan
        self.count[slot] = 0
        self.ring[slot, :, self.scol:self.ccol + 1] = np.nan
        self.scale0[slot] = np.nan
        self.cand0[slot] = np.nan

    def window(self, win: np.ndarray) -> np.ndarray:
        """Weighted descriptors (float32, as :meth:`~.estimator.BagOfGesturelets.weigh_descriptors`
        gives) of the centre frames of ``win`` (n, 5, F): :func:`~.descriptor.window_features` on the
        ring's columns, then the block weights, so the values are the batch descriptor's."""
        n = len(win)
        q = win[:, :, :self.nq].reshape(n, 5, 15, self.D)
        theta = win[:, :, self.acol:self.acol + N_ANGLES] if self.angles else None
        return self.estimator.weigh_descriptors(window_features(q, win[:, 2, self.scol], theta))

    def push_compiled(self, slots: list, poses, take, fid: int, scoring: tuple, can=None):
        """:meth:`push_numpy` and the scoring of the descriptors that are ready, in one compiled call
        (:func:`.online_kernels.pose_frame`): from the raw poses ``poses`` (n, J, C) of ``slots``
        (``take``: the canonical gather), or, ``poses`` None, from their canonical coordinates ``can``
        (n, 15, D). ``scoring``: the word arrays and the (n, CL + 1) output rows. Returns (ready list,
        descriptors, frame ids, rows), the last three for the ready slots, in order."""
        n = len(slots)
        bufs = self._out.get(n)
        if bufs is None:
            bufs = self._out[n] = (np.empty((n, 15, self.D)), np.empty(n, dtype=np.int64),
                                   np.empty((n, self.width), dtype=np.float32), np.empty(n), np.empty(n, dtype=np.bool_))
        cbuf, ix, d, ids, ok = bufs
        if n == 1:
            ix[0] = slots[0]
        else:
            ix[:] = slots
        state = (ix, float(fid), self.last, self.count, self.ring, self.scale0, self.cand0, self._layout, self._consts,
                 DERIVATIVE_KERNELS, self._arm_j, self._arm_s, self._w64, self._raw, d, ids, ok)
        if poses is not None:
            k = pose_frame(np.ascontiguousarray(poses, dtype=np.float64).reshape(n, -1), take, cbuf, *state, *scoring)
        else:
            k = track_frame(np.ascontiguousarray(can, dtype=np.float64), *state, *scoring)
        return ([True] * n if k == n else ok.tolist()), d[:k], ids[:k], scoring[-1][:k]

    def push_numpy(self, slots: list, can: np.ndarray, fid: int):
        """Push the newest canonical coordinates ``can`` (n, 15, D) of ``slots`` (any state).
        Returns the mask of slots that have a descriptor now, their descriptors and frame ids."""
        n = len(slots)
        ix = np.asarray(slots)
        seen = ~np.isnan(can[..., 0])
        last = np.where(seen[..., None], can, self.last[ix])
        self.last[ix] = last
        cnt = self.count[ix]
        has = cnt > 0
        ring_state = self.ring[ix, 4]
        cand = np.where(has, ring_state[:, self.ccol], self.cand0[ix])
        s = np.where(has, ring_state[:, self.scol], self.scale0[ix])
        c = scale_measurement(last, seen, self.cfg.scale)
        cand = np.where(np.isnan(c), cand, c)
        s = np.where(np.isnan(s), cand, s)
        s = self.a * cand + (1.0 - self.a) * s
        self.cand0[ix] = cand
        self.scale0[ix] = s
        if np.isnan(last[..., 0]).any():
            filled = fill_unseen(last)
            valid = ~np.isnan(s) & ~np.isnan(filled[..., 0]).any(axis=1)
        else:  # every joint known: nothing to fill
            filled = last
            valid = ~np.isnan(s)
        ready = np.zeros(n, dtype=bool)
        if not valid.any():
            return ready, None, None
        vi = np.flatnonzero(valid)
        vs = ix[vi]
        f = filled[vi]
        ring = self.ring[vs]
        new = ring[:, 5]
        new[:, :self.nq] = hip_centred(f).reshape(len(vi), -1)
        if self.angles:
            new[:, self.acol:self.acol + N_ANGLES] = joint_angles(f)
        new[:, self.scol] = s[vi]
        new[:, self.ccol] = cand[vi]
        new[:, self.fcol] = fid
        ring[:, :5] = ring[:, 1:].copy()
        c0 = cnt[vi]
        first = c0 == 0
        if first.any():  # a new track fills its whole ring with its first frame (edge padding)
            ring[first, :5] = new[first][:, None]
        self.ring[vs] = ring
        self.count[vs] = np.minimum(c0 + 1, 3)
        r = c0 + 1 >= 3  # the frame two back has its t+2 neighbour now
        if not r.any():
            return ready, None, None
        ready[vi[r]] = True
        win = ring[r, :5]
        return ready, self.window(win), win[:, 2, self.fcol]

    def flush(self, slot: int):
        """Descriptors and frame ids of a track's last (up to two) frames, padding with its last
        frame; (None, None) when there are none."""
        n = min(int(self.count[slot]), 2)
        if n == 0:
            return None, None
        ring = self.ring[slot:slot + 1, :5].copy()
        rows, ids = [], []
        for _ in range(n):
            ring[:, :-1] = ring[:, 1:].copy()
            rows.append(self.window(ring))
            ids.append(ring[0, 2, self.fcol])
        return np.concatenate(rows), np.array(ids)


class OnlineDetector:
    """``OnlineDetector(model).update(frame_index, {track_id: (J, C) pose}) -> [Detection]``.

    ``model`` is a :class:`~.model_io.GestureModel` or a fitted :class:`~.estimator.BagOfGesturelets`;
    ``labels`` restricts the labels reported; ``min_probability`` drops less certain events.
    A track not updated for ``max_idle_frames`` frames is flushed and forgotten.

    A model with its own frame rate (``estimator.fps``) gets every track re-timed to it
    (:class:`~.frame_rate.FrameRateAdapter` per track, :mod:`.frame_rate`): ``update`` takes each
    frame's ``time`` in seconds (a live stream's timestamps), or ``frame_index / source_fps``; the
    model's clock starts at ``origin`` (default: the first frame's time, 0 s for frame numbers). The events' frames are the
    stream's own frame numbers, as :meth:`~.estimator.BagOfGesturelets.detect` gives them offline."""

    def __init__(self, model, labels=None, min_probability: float = 0.0, max_idle_frames: int = 90,
                 emit_neutral: bool = False, source_fps: float | None = None, origin: float | None = None):
        est = estimator_of(model)
        self.estimator = est
        self.model_fps = None if getattr(est, "fps", None) is None else float(est.fps)
        if source_fps is not None and not (source_fps > 0 and np.isfinite(source_fps)):
            raise ValueError(f"source_fps must be a positive frame rate, got {source_fps!r}")
        self.source_fps = None if source_fps is None else float(source_fps)
        self._origin = None if origin is None else float(origin)
        self.labels = None if labels is None else {str(l) for l in labels}
        if self.labels is not None:
            unknown = self.labels - set(map(str, est.classes_))
            if unknown:
                raise ValueError(f"the model has no label(s) {', '.join(sorted(unknown))}; "
                                 f"it knows {', '.join(map(str, est.classes_))}")
        self.min_probability = float(min_probability)
        self.max_idle_frames = int(max_idle_frames)
        self.emit_neutral = emit_neutral
        self.C = len(est.classes_)
        cb = est.codebook_
        pc = getattr(est, "posture_codebook_", None)
        self._table = est.word_table_
        # the posture words (none: K = 0) as the kernels take them: centres, 2σ², their word-table rows
        # times their weight, scratch distances and nearest words
        CL = est.word_table_.shape[1]
        self._posture = (np.zeros((0, int(est.dim_)), dtype=np.float32), 1.0, np.zeros((0, CL), dtype=np.float32),
                         np.zeros(0, dtype=np.float32), np.zeros(1, dtype=np.int64))
        if pc is not None:  # the main words' rows and the posture words' rows, each times its weight
            share = np.float32(est.posture_weight)
            self._table = np.ascontiguousarray(est.word_table_[:cb.size] * (np.float32(1.0) - share))
            self._posture = (pc.centres, 2.0 * pc.sigma2, np.ascontiguousarray(est.word_table_[cb.size:] * share),
                             np.empty(pc.size, dtype=np.float32),
                             np.empty(max(1, min(int(est.neighbours), pc.size)), dtype=np.int64))
        self._b = est.b_
        self._bias = np.asarray(est.b_, dtype=np.float64).tolist()
        # |x - c|² - |x|² = |c|² - 2 x·c: -2·C is exact (a power of two)
        self._cm2 = np.ascontiguousarray(-2.0 * cb.centres_t, dtype=np.float32)
        self._norms = cb.norms
        self._two_sigma2 = 2.0 * cb.sigma2
        self._m = max(1, min(int(est.neighbours), cb.size))
        js = get_joint_set(est.joint_set)
        self._joint_set = js.name
        self._J = js.size
        self._use_3d = bool(est.use_3d)
        i1, i2 = canonical_sources(js.name)
        # flat (J·C) indices of both sources' coordinates, then of their scores (one per coordinate)
        self._flat_take = {}
        for C in (3, 4):
            src = np.stack([i1, i2])[:, :, None] * C  # (2, 15, 1)
            xy = src + np.arange(C - 1)
            self._flat_take[C] = np.concatenate([xy.ravel(), (np.broadcast_to(src, xy.shape) + C - 1).ravel()]).astype(np.int64)
        D = int(est.dim_)
        # poses the compiled lane reads as they come (the canonical gather; not the pinhole projection)
        self._compiled_shape = (self._J, D + 1) if D == 2 or self._use_3d else None
        self._trace = None  # a list: every scored step appends (slots, frame ids, scores, descriptors) (tests)
        self.reset()

    def reset(self):
        # re-timing to the model's rate: per track its adapter and the last stream frame it was seen in
        self._adapters: dict | None = None if self.model_fps is None else {}
        self._source_seen: dict[int, int] = {}
        self._rings = _Rings(self.estimator, capacity=8)
        self._core = DetectionCore.from_estimator(self.estimator, capacity=8, emit_neutral=self.emit_neutral)
        self._slots: dict[int, int] = {}
        self._free: list[int] = list(range(7, -1, -1))
        self._last_seen = [0] * 8
        self._next_idle_check = -(2 ** 62)
        self._alloc_rows(8)

    def _alloc_rows(self, n: int):
        CL = self._table.shape[1]
        self._row = np.ones((n, CL + 1), dtype=np.float32)  # word-table terms | 1 (the step count)
        self._scoring_args = (self._cm2, self._norms, self._two_sigma2, self._table,
                              np.empty((n, self._cm2.shape[1]), dtype=np.float32), np.empty(self._m, dtype=np.int64),
                              *self._posture)

    @property
    def tracks(self) -> list[int]:
        return list(self._slots)

    def _slot(self, track: int) -> int:
        s = self._slots.get(track)
        if s is not None:
            return s
        if not self._free:
            cap = self._rings.capacity
            self._rings.grow(2 * cap)
            self._core.grow(2 * cap)
            self._last_seen += [0] * cap
            self._free = list(range(2 * cap - 1, cap - 1, -1))
        s = self._free.pop()
        self._rings.reset_slot(s)
        self._core.reset_slots([s])
        self._slots[track] = s
        return s

    def _canonical(self, arr: np.ndarray) -> np.ndarray:
        """``(n, J, C)`` poses -> ``(n, 15, D)`` float64, as :func:`~.descriptor.canonical_coords`
        (per canonical joint the mean of its two sources, compiled: :func:`.online_kernels.canonical_into`)."""
        if arr.ndim != 3 or arr.shape[1] != self._J or arr.shape[2] not in (3, 4):
            raise ValueError(f"poses must have shape ({self._J}, 3|4) for joint set {self._joint_set!r}, "
                             f"got {arr.shape[1:]}")
        n, _, C = arr.shape
        if C == 4 and not self._use_3d:  # camera space: the pinhole projection
            can = canonical_coords(arr, self._joint_set, False)
        else:
            can = np.empty((n, 15, C - 1))
            canonical_into(np.ascontiguousarray(arr, dtype=np.float64).reshape(n, -1), self._flat_take[C], can)
        if can.shape[2] != self._rings.D:
            raise ValueError(f"the model takes {self._rings.D}D joints, these poses give {can.shape[2]}D")
        return can

    def _score(self, d: np.ndarray) -> np.ndarray:
        """Soft-assigned word-table terms of descriptors ``d``: ``(n, C + L + 1)`` float32, the class
        terms (scores less the SVM bias), the probability terms and a last column of ones (a view
        of a buffer: use it before the next call). Compiled: :func:`.online_kernels.scored_terms`."""
        scoring = self._scoring(len(d))
        scored_terms(np.ascontiguousarray(d, dtype=np.float32), *scoring)
        return scoring[-1]

    def _scoring(self, n: int) -> tuple:
        """The word arrays, scratch and the first ``n`` output rows, as the kernels take them."""
        if n > len(self._row):
            self._alloc_rows(2 * n)
        return self._scoring_args + (self._row[:n],)

    def _wrap(self, events, slot_to_track) -> list[Detection]:
        out = []
        classes = self.estimator.classes_
        for slot, c, a, b, e, sc, p in events:
            label = str(classes[c])
            if self.labels is not None and label not in self.labels:
                continue
            if p < self.min_probability:
                continue
            out.append(Detection(track=slot_to_track[slot], label=label, start=a, end=b, emitted=e,
                                 score=sc, probability=p))
        return out

    def _step(self, slot_list: list, d: np.ndarray, fids: np.ndarray, emitted: int, one_by_one: bool = False,
              row: np.ndarray | None = None) -> list:
        """Score descriptors ``d`` (one row per slot of ``slot_list``, or, ``one_by_one``, successive
        frames of the one slot; ``row``: their terms, when already scored) and step the detection core."""
        if row is None:
            row = self._score(d)
        if self._trace is not None:
            self._trace.append((list(slot_list) * (len(d) if one_by_one else 1), np.array(fids, dtype=np.int64),
                                row[:, :self.C] + self._b, np.array(d)))
        rows = row.tolist()
        C = self.C
        crows = [r[C:] for r in rows]
        if not isinstance(fids, list):
            fids = np.asarray(fids).tolist()
        if not one_by_one:
            return self._core._step(slot_list, fids, rows, crows, emitted, self._bias)
        events = []
        for k in range(len(rows)):
            events += self._core._step(slot_list, fids[k:k + 1], rows[k:k + 1], crows[k:k + 1], emitted, self._bias)
        return events

    def update(self, frame_index: int, poses: dict, time: float | None = None) -> list[Detection]:
        """Feed one frame: ``poses`` maps track id -> ``(J, C)`` pose in the model's joint set
        (absent tracks are simply not updated); ``time``: the frame's time in seconds (read by a
        model with its own frame rate; default ``frame_index / source_fps``). Returns the detections
        emitted at this frame."""
        if self._adapters is not None:
            return self._update_retimed(int(frame_index), poses, time)
        return self._update(int(frame_index), poses)

    def _update_retimed(self, f: int, poses: dict, time: float | None) -> list[Detection]:
        """:meth:`update` of a model with its own rate: each track's frames through its adapter, the
        model frames they complete stepped in order (the tracks of one model frame together), the
        events mapped back to the stream's frames; tracks idle by the stream's frames."""
        if time is None:
            if self.source_fps is None:
                raise ValueError("this model re-times tracks to its own frame rate: give each frame's time "
                                 "(seconds) or the stream's frame rate (source_fps)")
            time = f / self.source_fps
            if self._origin is None:  # frame numbers: frame 0 at 0 s, as recordings are read offline
                self._origin = 0.0
        elif self._origin is None:
            self._origin = float(time)
        adapters, seen = self._adapters, self._source_seen
        rows: dict[int, dict] = {}
        for t, p in poses.items():
            seen[t] = f
            ad = adapters.get(t)
            if ad is None:
                ad = adapters[t] = FrameRateAdapter(self.model_fps, origin=self._origin, keep=ADAPTER_HISTORY)
            p = np.asarray(p)
            if p.ndim != 2:
                raise ValueError(f"poses must have shape ({self._J}, 3|4) for joint set {self._joint_set!r}, "
                                 f"got {p.shape}")
            if not any(c > 0 for c in p[:, -1].tolist()):
                continue  # not seen in this frame (as offline: such a frame is not fed)
            for k, q in ad.push(f, p, time):
                rows.setdefault(k, {})[t] = q
        out: list[Detection] = []
        if len(rows) == 1:  # the usual case: every track's frame completes the same model frame
            for k, group in rows.items():
                out = self._update(k, group, check_idle=False)
        else:
            for k in sorted(rows):
                out += self._update(k, rows[k], check_idle=False)
        if out:
            out = [self._to_source(e) for e in out]
        if f >= self._next_idle_check and self.max_idle_frames >= 0:
            self._next_idle_check = f + 1 + self.max_idle_frames // 4
            for t in [t for t, last in seen.items() if f - last > self.max_idle_frames]:
                out += self.drop_track(t)
        return out

    def _to_source(self, e: Detection) -> Detection:
        a, b, em = self._adapters[e.track].source_frames(e.start, e.end, e.emitted)
        e.start, e.end, e.emitted = a, b, em
        return e

    def _update(self, f: int, poses: dict, check_idle: bool = True) -> list[Detection]:
        n = len(poses)
        if not n:
            return self._check_idle(f, []) if check_idle else []
        rings = self._rings
        slots_of = self._slots
        if n == 1:  # one person (the usual case): no stacking, no sorting
            for t, p in poses.items():
                slot = slots_of.get(t)
            if slot is None:
                slot = self._slot(int(t))
            sl = [slot]
            arr = np.asarray(p)[None]
        else:
            tracks = list(poses)
            sl = []
            for t in tracks:
                s = slots_of.get(t)
                sl.append(self._slot(int(t)) if s is None else s)
            if any(a > b for a, b in zip(sl, sl[1:])):  # ascending slots: contiguous runs are views
                order = sorted(range(n), key=sl.__getitem__)
                sl = [sl[i] for i in order]
                tracks = [tracks[i] for i in order]
            arr = np.stack([np.asarray(poses[t]) for t in tracks])
        seen = self._last_seen
        for s in sl:
            seen[s] = f
        if rings.compiled:  # every track in one compiled call
            if arr.shape[1:] == self._compiled_shape:
                ready, d, fids, row = rings.push_compiled(sl, arr, self._flat_take[arr.shape[2]], f, self._scoring(n))
            else:  # the pinhole projection (or a shape error) first
                ready, d, fids, row = rings.push_compiled(sl, None, None, f, self._scoring(n), self._canonical(arr))
            part = ([s for s, r in zip(sl, ready) if r], d, fids, row) if len(d) else None
        else:
            part = self._push_numpy(sl, self._canonical(arr), f)
        out: list[Detection] = []
        if part is not None:
            ps, d, fids, row = part
            events = self._step(ps, d, fids, f, row=row)
            if events:
                out = self._wrap(events, {s: t for t, s in slots_of.items()})
        return self._check_idle(f, out) if check_idle else out

    def _push_numpy(self, sl: list, can: np.ndarray, f: int):
        """:meth:`_Rings.push_numpy` (descriptor forms the kernels do not take). Returns (slots,
        descriptors, frame ids, None) of the descriptors that are ready, in slot order, or None."""
        ready, d, fids = self._rings.push_numpy(sl, can, f)
        if d is None:
            return None
        return [s for s, r in zip(sl, ready.tolist()) if r], d, fids, None

    def _check_idle(self, f: int, out: list) -> list[Detection]:
        """Every quarter of ``max_idle_frames``: drop the tracks not seen for longer (their last
        detections join ``out``)."""
        if f >= self._next_idle_check and self.max_idle_frames >= 0:
            self._next_idle_check = f + 1 + self.max_idle_frames // 4
            idle = [t for t, s in self._slots.items() if f - self._last_seen[s] > self.max_idle_frames]
            for t in idle:
                out += self.drop_track(t)
        return out

    def drop_track(self, track_id: int) -> list[Detection]:
        """Forget a track; its pending frames are scored (padded with its last frame) and an armed
        gesture is emitted. Returns those last detections."""
        slot = self._slots.get(track_id)
        if self._adapters is not None:
            self._source_seen.pop(track_id, None)
            adapter = self._adapters.pop(track_id, None)
        if slot is None:
            return []
        events = []
        last = int(self._last_seen[slot])
        d, ids = self._rings.flush(slot)
        if d is not None:  # scored together, stepped one after the other
            events += self._step([slot], d, ids, last, one_by_one=True)
        events += self._core.finish(slot, last)
        out = self._wrap(events, {slot: track_id})
        if self._adapters is not None and out:
            for e in out:
                e.start, e.end, e.emitted = adapter.source_frames(e.start, e.end, e.emitted)
        del self._slots[track_id]
        self._rings.reset_slot(slot)
        self._free.append(slot)
        return out

    def flush(self) -> list[Detection]:
        """End of stream: drop every track, returning their last detections."""
        out = []
        for t in list(self._slots):
            out += self.drop_track(t)
        if self._adapters is not None:
            self._adapters.clear()
            self._source_seen.clear()
        return out


_warming = [0]  # warm-ups running (several apps may share a process)
_warming_lock = threading.Lock()


def warming_up() -> bool:
    """True while a :func:`warm_up_in_background` compiles the kernels: a caller that must not wait
    (a live stream) can start its detector once this is False."""
    return _warming[0] > 0


def warm_up(model) -> float:
    """Compile the online detector's kernels for ``model`` (numba keeps them in its cache, so later
    processes only load them): a throwaway detector sees a few frames of one, then two made-up people.
    Returns the seconds it took (several, once per installation; a fraction of one from the cache)."""
    import time

    t0 = time.perf_counter()
    det = OnlineDetector(model, max_idle_frames=-1, source_fps=30.0)  # a re-timing model needs a frame rate
    J, C = det._compiled_shape or (det._J, 3)
    rng = np.random.default_rng(0)
    people = [np.concatenate([rng.uniform(50.0, 250.0, (J, C - 1)), np.ones((J, 1))], axis=1) for _ in range(2)]
    for f in range(12):
        det.update(f, {0: people[0]} if f < 6 else {0: people[0], 1: people[1]})
    if not det._use_3d:  # camera-space joints (x, y, z, score): the pinhole projection, then the kernels
        metres = np.concatenate([people[0][:, :2] / 100.0, np.full((J, 1), 2.0), np.ones((J, 1))], axis=1)
        for f in range(12, 16):
            det.update(f, {2: metres})
    det.flush()
    return time.perf_counter() - t0


def warm_up_in_background(model, done=None) -> threading.Thread:
    """:func:`warm_up` in a daemon thread; :func:`warming_up` is True from this call until it ends.
    ``done(seconds, error)`` is called at the end (``error`` the exception, or None)."""
    with _warming_lock:
        _warming[0] += 1

    def run():
        t, err = 0.0, None
        try:
            t = warm_up(model)
        except Exception as e:  # the first detector compiles them instead
            err = e
        finally:
            with _warming_lock:
                _warming[0] -= 1
        if done is not None:
            done(t, err)
    thread = threading.Thread(target=run, name="detector-warm-up", daemon=True)
    thread.start()
    return thread
