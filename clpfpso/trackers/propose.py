"""Limb proposals from the silhouettes: where a lost arm or leg can be, read off the frame rather than searched.

The swarm and the limb refinement (:mod:`clpfpso.trackers.refine`) search around the previous estimate; a
limb that the track lost (a dance's arm swung over the head, a kick's leg thrown back while the estimate
kept it down) is then several spreads away in 4 DOFs and is found only by chance.  But the frame shows it: the
silhouette pixels that the rest of the estimated body does not explain.  For each limb this stage

1. takes a fixed table of :data:`PROPOSE_TABLE` limb configurations drawn uniformly within the joint limits
   (Philox, the tracker's seed, stream ``STREAM_LIMB_PROPOSE``), each as 4 points (mid upper segment, elbow or
   knee, mid lower segment, wrist or ankle) relative to the limb's attachment point with the trunk at zero
   (:meth:`clpfpso.body.BodyModel.limb_parents`: moving them onto this frame's trunk is one rotation);
2. scores each configuration on the frame: a point is *consistent* when every camera that images it but at
   most one sees it within :data:`PROPOSE_TOL_PX` of the silhouette (a prop or a hole may hide it in one view),
   and *new* in a camera where it falls on silhouette that the estimate's other segments leave unexplained
   (their trapezoids are the fitness's, reference.fitness_trapezoids, filled by OpenCV: its pixel rule differs
   from the fitness's, reference.fitness_rasterize, by at most a pixel at the rims, which the 2 px grow
   covers; the oracle's rule would cost ~9 ms a frame more);
3. ranks the configurations by consistent points, then by new (camera, point) hits, keeps the best
   :data:`PROPOSE_POOL` x ``k`` and picks ``k`` of them far apart (farthest-point sampling of the elbow and
   wrist positions, from the best), so that the ``k`` proposals cover the places the limb could be.

:func:`propose_limbs` scores the proposals with the tracker's fitness as the limb refinement scores its
candidates (rows: the estimate, then ``k`` per limb with that limb replaced; the robust gain over the estimate),
polishes each limb's best few (:data:`PROPOSE_POLISH_TOP`, Philox normals of :data:`PROPOSE_POLISH_SPREAD`:
counter (block, row, frame * 64 + 1, STREAM_LIMB_PROPOSE), apart from the table's counters), and picks among
proposals and polished rows together, the gaining limbs combined when that gains more
(reference.trk_limb_select / trk_limb_choice); the tracker adopts it when it fits better by ``limb_margin``.
The stage only proposes; the fitness decides, so a proposal that the silhouettes suggest but the edges and
colours refute is not taken.

All host numpy (OpenCV for the masks): deterministic for a seed, the same proposals on every device.
"""
from __future__ import annotations

import cv2
import numpy as np

from ..body import SEGMENT_NAMES
from ..errors import InputError
from ..layout import NDOF, STREAM_LIMB_PROPOSE
from ..reference import (LIMB_FIRST, LIMB_WIDTH, fitness_trapezoids, trk_limb_choice, trk_limb_select,
                         trk_randoms, trk_robust_gain, uniform)

# configurations per limb in the table: a table of 20000 held one within 80 mm of 94 % of the far (> 100 mm)
# true wrists and ankles of an offline probe (dance_a, README Accuracy); 8192 keeps a frame at ~40 ms on one core
PROPOSE_TABLE = 8192
# a point counts as inside a view's silhouette within this distance [working pixels]: the cones are not the
# person's shape and the table is coarse
PROPOSE_TOL_PX = 2.0
# the proposals are picked far apart among the best PROPOSE_POOL x k configurations
PROPOSE_POOL = 4
# the polish: each limb's best PROPOSE_POLISH_TOP proposals (by robust gain) moved by PROPOSE_POLISH_SPREAD
# [rad] normals, as many rows as the proposals (the table's configurations are ~0.3-0.4 rad apart per DOF, so the
# proposal nearest a true arm often has its elbow or its rotation off and fits worse than a wrong pose)
PROPOSE_POLISH_TOP = 4
PROPOSE_POLISH_SPREAD = 0.15
# where along the upper and the lower segment the points sit (1: the elbow or knee, the wrist or ankle)
_ALONG = (0.5, 1.0)
# each limb's two segments (indices into clpfpso.body.SEGMENT_NAMES), as LIMB_FIRST orders the limbs
_LIMB_SEGMENTS = tuple((SEGMENT_NAMES.index(u), SEGMENT_NAMES.index(lo))
                       for u, lo in (("luarm", "llarm"), ("ruarm", "rlarm"), ("luleg", "llleg"), ("ruleg", "rlleg")))


def limb_table(body, lower, upper, seed: int, m: int = PROPOSE_TABLE):
    """``(configs, points)``: ``configs`` (4, m, 4) float64 limb DOFs uniform within ``[lower, upper]`` (Philox:
    counter i of stream STREAM_LIMB_PROPOSE, limb-major), ``points`` (4, m, 4, 3) mm the configurations' points
    (:data:`_ALONG` on the upper, then on the lower segment) relative to the limb's attachment point, with the
    pelvis and torso angles zero (body.limb_parents)."""
    nl = len(LIMB_FIRST)
    u = uniform(nl * m * LIMB_WIDTH, int(seed), STREAM_LIMB_PROPOSE).astype(np.float64).reshape(nl, m, LIMB_WIDTH)
    lo, hi = np.asarray(lower, np.float64), np.asarray(upper, np.float64)
    configs = np.empty_like(u)
    points = np.empty((nl, m, 2 * len(_ALONG), 3))
    zero = np.zeros(NDOF)
    tops = [top for _, top in body.limb_parents(zero)]
    for li, d0 in enumerate(LIMB_FIRST):
        sl = slice(d0, d0 + LIMB_WIDTH)
        configs[li] = lo[sl] + (hi[sl] - lo[sl]) * u[li]
        S = np.repeat(zero[None], m, axis=0)
        S[:, sl] = configs[li]
        E = body.forward(S)
        up, low = _LIMB_SEGMENTS[li]
        a, b, c = E[:, up, 0], E[:, up, 1], E[:, low, 1]
        pts = [a + t * (b - a) for t in _ALONG] + [b + t * (c - b) for t in _ALONG]
        points[li] = np.stack(pts, axis=1) - tops[li]
    return configs, points


def _fill_segments(tz, cam: int, slots, shape) -> np.ndarray:
    """uint8 mask of the drawable slots ``slots`` of camera ``cam`` of one state's trapezoids ``tz``."""
    m = np.zeros(shape, np.uint8)
    for s in slots:
        q = tz["corners"][0, cam, s]
        if tz["drawable"][0, cam, s] and np.all(np.isfinite(q)):
            cv2.fillConvexPoly(m, np.rint(q).astype(np.int32), 1)
    return m


class LimbProposer:
    """Proposals for one tracker (module docstring): :meth:`rows` gives the estimate and ``k`` proposals per
    limb, in the row layout of reference.trk_limb_candidates.  ``cameras`` at the working resolution
    (``size`` = the fitness canvas), ``lower`` / ``upper`` the tracker's limits."""

    def __init__(self, body, cameras, size, lower, upper, seed: int, k: int, m: int = PROPOSE_TABLE,
                 tol_px: float = PROPOSE_TOL_PX, pool: int = PROPOSE_POOL):
        if int(k) < 1 or int(m) < int(k):
            raise InputError(f"limb proposals need 1 <= k <= {m} (the table's size), got k={k}",
                             field="limb_propose")
        self.body, self.cameras, self.size = body, list(cameras), (int(size[0]), int(size[1]))
        self.k, self.tol, self.pool = int(k), float(tol_px), int(pool)
        self.lower, self.upper = np.asarray(lower, np.float32), np.asarray(upper, np.float32)
        self.configs, self.points = limb_table(body, lower, upper, seed, int(m))
        r = int(np.floor(self.tol))      # "within tol pixels": a disc of that radius
        self._grow_tol = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))

    def _views(self, silhouettes):
        """Per camera: (its silhouette cropped to its size, the silhouette grown by the tolerance)."""
        out = []
        for cam, s in zip(self.cameras, silhouettes):
            w, h = int(cam.size[0]), int(cam.size[1])
            sil = (np.asarray(s)[:h, :w] > 0).astype(np.uint8)
            out.append((sil, cv2.dilate(sil, self._grow_tol) > 0))
        return out

    def _project(self, pts):
        """Pixels (C, n) of points ``pts`` (n, 3) in every camera as integer (u, v), and whether it images them."""
        out = []
        for cam in self.cameras:
            uv, ok = cam.project(pts, return_valid=True)
            w, h = int(cam.size[0]), int(cam.size[1])
            u = np.rint(np.where(ok, uv[:, 0], -1.0)).astype(np.int64)
            v = np.rint(np.where(ok, uv[:, 1], -1.0)).astype(np.int64)
            ok = ok & (u >= 0) & (u < w) & (v >= 0) & (v < h)
            out.append((np.where(ok, u, 0), np.where(ok, v, 0), ok))
        return out

    def _score(self, pix, sel, maps):
        """(consistent (n,) bool, new hits (n,) int) of the points ``sel`` of projections ``pix`` against one
        limb's per-camera (silhouette, unexplained silhouette) masks, both grown by the tolerance."""
        nseen = np.zeros(len(sel), np.int32)
        nin = np.zeros(len(sel), np.int32)
        nnew = np.zeros(len(sel), np.int32)
        for (u, v, ok), (near, new) in zip(pix, maps):
            u, v, ok = u[sel], v[sel], ok[sel]
            nseen += ok
            nin += ok & near[v, u]
            nnew += ok & new[v, u]
        return (nseen >= 1) & (nin >= nseen - 1), nnew

    def rows(self, state, observation) -> np.ndarray:
        """``(1 + 4 k, NDOF)`` float32: ``state``, then per limb (LIMB_FIRST order) ``k`` copies of it with that
        limb's DOFs set to a proposal (the state itself where fewer than ``k`` configurations exist).

        Two passes, to project fewer points: the wrists and ankles first; the other points only of the
        configurations whose end is consistent (all of them when fewer than the pool are; the others then rank
        after them)."""
        x = np.asarray(state, np.float64).reshape(NDOF)
        nl, k = len(LIMB_FIRST), self.k
        out = np.repeat(x[None].astype(np.float32), 1 + nl * k, axis=0)
        views = self._views(observation.silhouettes)
        tz = fitness_trapezoids(self.body, self.cameras, x[None], *self.size)
        nslot = tz["corners"].shape[2]
        # the estimate's segments drawn per camera: the trunk's (with a skirt) and each limb's
        trunk = [s for s in range(nslot) if not any(s in seg for seg in _LIMB_SEGMENTS)]
        # the other segments grown by 2 px: a silhouette's rim around them (the cones are not the person's
        # shape) is not body they leave unexplained
        grow = np.ones((5, 5), np.uint8)
        drawn = []
        for c, (sil, _) in enumerate(views):
            drawn.append([_fill_segments(tz, c, trunk, sil.shape)] +
                         [_fill_segments(tz, c, seg, sil.shape) for seg in _LIMB_SEGMENTS])
        maps = []      # per limb, per camera: (silhouette, silhouette the other segments leave unexplained), grown
        for li in range(nl):
            mm = []
            for c, (sil, near) in enumerate(views):
                other = drawn[c][0].copy()
                for lj in range(nl):
                    if lj != li:
                        other |= drawn[c][1 + lj]
                new = (sil > 0) & (cv2.dilate(other, grow) == 0)
                mm.append((near, cv2.dilate(new.astype(np.uint8), self._grow_tol) > 0))
            maps.append(mm)
        m, p = self.points.shape[1:3]
        W = np.stack([(self.points[li].reshape(-1, 3) @ R.T + top).reshape(m, p, 3)
                      for li, (R, top) in enumerate(self.body.limb_parents(x))])
        n_cons = np.zeros((nl, m), np.int32)
        n_new = np.zeros((nl, m), np.int32)
        # pass 1: the limbs' ends
        pix = self._project(W[:, :, p - 1].reshape(-1, 3))
        todo = []
        for li in range(nl):
            cons, new = self._score(pix, np.arange(li * m, (li + 1) * m), maps[li])
            n_cons[li], n_new[li] = cons, new
            keep = np.flatnonzero(cons)
            todo.append(keep if len(keep) >= self.pool * k else np.arange(m))
        # pass 2: the other points of the configurations kept
        rest = np.concatenate([W[li][todo[li], :p - 1].reshape(-1, 3) for li in range(nl)])
        pix = self._project(rest)
        at = 0
        for li, d0 in enumerate(LIMB_FIRST):
            t = todo[li]
            cons, new = self._score(pix, np.arange(at, at + len(t) * (p - 1)), maps[li])
            at += len(t) * (p - 1)
            n_cons[li, t] += cons.reshape(len(t), p - 1).sum(axis=1)
            n_new[li, t] += new.reshape(len(t), p - 1).sum(axis=1)
            scored = np.zeros(m, bool)
            scored[t] = True
            # scored first, then consistent points, then new (camera, point) hits, then the table's order
            order = np.lexsort((np.arange(m), -n_new[li], -n_cons[li], ~scored))
            cand = order[:min(m, self.pool * k)]
            feat = W[li][cand][:, [len(_ALONG) - 1, p - 1]].reshape(len(cand), 6)
            chosen = [0]
            dmin = np.linalg.norm(feat - feat[0], axis=1)
            while len(chosen) < min(k, len(cand)):
                j = int(np.argmax(dmin))
                chosen.append(j)
                dmin = np.minimum(dmin, np.linalg.norm(feat - feat[j], axis=1))
            sel = cand[np.asarray(chosen)]
            rows = slice(1 + li * k, 1 + li * k + len(sel))
            sl = slice(d0, d0 + LIMB_WIDTH)
            out[rows, sl] = np.clip(self.configs[li][sel].astype(np.float32), self.lower[sl], self.upper[sl])
        return out


def evaluations(k: int) -> int:
    """Evaluations of the stage a frame at ``k`` proposals per limb, at most: the proposals with the estimate,
    the polished rows, the combination of gaining limbs, and the tracker's score of the pose it adopts."""
    return 8 * int(k) + 3 if k else 0


def polish_rows(rows, f, k: int, seed: int, frame: int, top: int = PROPOSE_POLISH_TOP,
                spread: float = PROPOSE_POLISH_SPREAD, lower=None, upper=None) -> np.ndarray:
    """``(1 + 4 k, NDOF)`` float32 rows in the same layout as ``rows`` (the proposals, per-camera fitness
    ``f``): per limb its ``top`` best proposals by robust gain over row 0 (the first of equals), each moved
    ``k // top`` times (the best ones once more when ``top`` does not divide ``k``) by ``spread`` normals within
    ``[lower, upper]``."""
    rows = np.asarray(rows, np.float32)
    nl = len(LIMB_FIRST)
    g = trk_robust_gain(f[0], f[1:]).reshape(nl, k)
    top = max(1, min(int(top), k))
    noise = trk_randoms(nl * k, LIMB_WIDTH, seed, frame, 1, STREAM_LIMB_PROPOSE, normal=True)
    out = np.repeat(rows[:1], 1 + nl * k, axis=0)
    for li, d0 in enumerate(LIMB_FIRST):
        sl = slice(d0, d0 + LIMB_WIDTH)
        best = np.argsort(-g[li], kind="stable")[:top]
        src = rows[1 + li * k + best[np.arange(k) % top], sl]
        moved = src + np.float32(spread) * noise[li * k:(li + 1) * k]
        if lower is not None:
            moved = np.clip(moved, np.asarray(lower, np.float32)[sl], np.asarray(upper, np.float32)[sl])
        out[1 + li * k:1 + (li + 1) * k, sl] = moved
    return out


def _interleave(a, b, k: int) -> np.ndarray:
    """Rows ``a`` and ``b`` (each 1 + 4 k) as one set of 1 + 4 (2 k): row 0, then per limb a's k and b's k."""
    parts = [a[:1]]
    for li in range(len(LIMB_FIRST)):
        parts += [a[1 + li * k:1 + (li + 1) * k], b[1 + li * k:1 + (li + 1) * k]]
    return np.concatenate(parts)


def propose_limbs(proposer: LimbProposer, state, observation, evaluate, seed: int, frame: int):
    """The stage on one frame: ``(pose (NDOF,) float32, changed)`` -- ``state`` with the limbs that the
    proposals and their polish (module docstring) find best by robust gain, or ``state`` itself
    (``changed`` False) when no limb gains.  ``evaluate``: (n, NDOF) float32 -> (n, ncam) per-camera fitness;
    two calls, and a third when several limbs gain (their combination is scored)."""
    k = proposer.k
    rows = proposer.rows(state, observation)
    f = np.asarray(evaluate(rows), np.float32)
    pol = polish_rows(rows, f, k, seed, frame, lower=proposer.lower, upper=proposer.upper)
    fp = np.asarray(evaluate(pol[1:]), np.float32)
    both = _interleave(rows, pol, k)
    fb = _interleave(f, np.concatenate([f[:1], fp]), k)
    comb, ngains, single, g_single = trk_limb_select(both, fb, 2 * k)
    f_comb = np.asarray(evaluate(comb[None]), np.float32)[0] if ngains > 1 else None
    c = trk_limb_choice(fb[0], f_comb, ngains, single, g_single)
    if c == 0:
        return both[0].copy(), False
    return (comb if c < 0 else both[c].copy()), True
