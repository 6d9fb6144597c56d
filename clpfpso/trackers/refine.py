"""Limb refinement after a frame's search: each limb searched on its own, the rest of the body held.

The swarm searches all 26 DOFs at once with a spread made for the motion model; a limb that moved several
spreads in one frame (a dance's wrist at 6-8 m/s moves 25-30 cm a frame at 25 fps) is rarely found there, because
a particle must get every other DOF right too.  With the trunk in place (the trunk's error is a third of the
limbs' on the motion test set) the fitness of one limb given the rest is nearly separable from the other limbs',
so four small searches of 4 DOFs each (shoulder or hip abduction, flexion, rotation; elbow or knee) find what one
search of 26 does not.  Rounds go from wide to narrow; each round scores every limb's candidates in one
evaluation around the best pose so far and keeps the best limb alone or, when it gains more, every gaining
limb's best at once (scored once more: limbs overlap in the silhouettes, so the combination is checked, not
assumed).

Randomness: Philox through reference.trk_randoms (counter: DOF block (0 uniforms, 1 normals), candidate,
frame * 64 + round, stream layout.STREAM_LIMB_REFINE), so the candidates are the same on every device for a seed.
"""
from __future__ import annotations

import numpy as np

from ..layout import NDOF, STREAM_LIMB_REFINE

# first DOF of each limb's 4 (body.DOF_NAMES): left arm, right arm, left leg, right leg
LIMB_FIRST = (10, 14, 18, 22)
LIMB_WIDTH = 4
# the spread of each round [rad] and the share of a round's candidates drawn uniformly within the limits
# (only in the first round: a limb lost for several frames is not near its last estimate any more)
LIMB_SPREADS = (0.6, 0.25, 0.1)
LIMB_UNIFORM = 0.25


def limb_candidates(base, k: int, spread: float, uniform: float, lower, upper, seed: int, frame: int,
                    round_: int) -> np.ndarray:
    """``(len(LIMB_FIRST) * k, NDOF)`` float32: ``k`` variants of ``base`` per limb, only that limb's DOFs moved.

    Candidate j of limb l: the first ``round(uniform * k)`` are drawn uniformly within ``[lower, upper]``, the
    others as ``base + spread * N(0, 1)`` clamped into the limits."""
    from ..reference import trk_randoms
    base = np.asarray(base, np.float32)
    lower, upper = np.asarray(lower, np.float32), np.asarray(upper, np.float32)
    nl = len(LIMB_FIRST)
    out = np.repeat(base[None], nl * k, axis=0)
    nu = int(round(uniform * k))
    u = trk_randoms(nl * k, LIMB_WIDTH, seed, frame, round_, STREAM_LIMB_REFINE)
    g = trk_randoms(nl * k, LIMB_WIDTH, seed, frame, round_, STREAM_LIMB_REFINE, block0=1, normal=True)
    for li, d0 in enumerate(LIMB_FIRST):
        sl = slice(d0, d0 + LIMB_WIDTH)
        rows = slice(li * k, (li + 1) * k)
        lo, hi = lower[sl], upper[sl]
        moved = np.clip(base[sl] + np.float32(spread) * g[rows], lo, hi)
        moved[:nu] = lo + (hi - lo) * u[rows][:nu]
        out[rows, sl] = moved
    return out


def robust_gain(f_base, f_cand) -> np.ndarray:
    """The fitness gain of each candidate over the base, per camera ``(n, ncam)`` against ``(ncam,)``, summed
    over the cameras without the one that gained most (with 3+ cameras), over the number of cameras: a move
    that only one view asks for (a prop hides the subject there, its silhouette is broken) gains nothing."""
    d = np.asarray(f_base, np.float64)[None, :] - np.asarray(f_cand, np.float64).reshape(-1, len(f_base))
    g = d.sum(axis=1)
    if d.shape[1] >= 3:
        g = g - d.max(axis=1)
    return g / d.shape[1]


def refine_limbs(base, f_base, evaluate, lower, upper, seed: int, frame: int, k: int,
                 spreads=LIMB_SPREADS, uniform: float = LIMB_UNIFORM):
    """The best pose found from ``base`` (per-camera fitness ``f_base``, (ncam,)) by the rounds of
    :data:`LIMB_SPREADS`, and its per-camera fitness: ``(state (NDOF,) float32, f_cam)``; ``base`` itself when
    nothing gains (:func:`robust_gain`).  ``evaluate``: (n, NDOF) float32 -> (n, ncam) per-camera fitness."""
    best = np.asarray(base, np.float32).copy()
    fb = np.asarray(f_base, np.float64).reshape(-1)
    nl = len(LIMB_FIRST)
    for r, spread in enumerate(spreads):
        cands = limb_candidates(best, k, spread, uniform if r == 0 else 0.0, lower, upper, seed, frame, r)
        fc = np.asarray(evaluate(cands), np.float64).reshape(nl * k, -1)
        g = robust_gain(fb, fc).reshape(nl, k)
        j = np.argmax(g, axis=1)
        gains = [li for li in range(nl) if g[li, j[li]] > 0]
        if not gains:
            continue
        top = max(gains, key=lambda li: g[li, j[li]])
        single, f_single, g_single = cands[top * k + j[top]], fc[top * k + j[top]], g[top, j[top]]
        if len(gains) > 1:
            # every gaining limb's best at once, kept when it gains more than the best limb alone (limbs
            # overlap in the silhouettes: two arms can both explain one blob, so the combination is scored)
            comb = best.copy()
            for li in gains:
                d0 = LIMB_FIRST[li]
                comb[d0:d0 + LIMB_WIDTH] = cands[li * k + j[li], d0:d0 + LIMB_WIDTH]
            f_comb = np.asarray(evaluate(comb[None]), np.float64).reshape(-1)
            if robust_gain(fb, f_comb[None])[0] > g_single:
                best, fb = comb, f_comb
                continue
        best, fb = single.copy(), f_single
    assert best.shape == (NDOF,)
    return best, fb
