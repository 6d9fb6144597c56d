"""Trackers over shared device state: PF, PSO, PF-PSO (the paper) and APF (Deutscher et al.).

``Tracker(body, cameras, algorithm="pfpso", particles=None, iterations=None, swarms=4, seed=0, device=None,
**tuning)`` (particles x iterations by default 100 x 30 for PF-PSO, 300 x 10 for PSO: base.SWARM_SPLIT)
returns the tracker object of that algorithm; ``tracker.initialize(state | joints)`` then
``tracker.step(observation) -> Estimate`` per frame. ``track(sequence, ...)`` runs a whole sequence
(clpfpso.trackers.run). Same seed and device -> bit-identical output.  ``BatchTracker(body, cameras, B,
seeds=[...], ...)`` advances B sequences in the same launches (clpfpso.trackers.batch).

Equal budgets as in the paper's tables: PF with 10 N particles vs PSO and PF-PSO with N particles and 10
iterations; APF with L layers of 10 N / L particles (PF-PSO's default spends the same 3000 evaluations as
100 particles x 30 iterations, measured better than the paper's 300 x 10).
"""
from __future__ import annotations

from .base import Estimate, TrackerBase, algorithm_key, default_split
from .apf import APFTracker
from .pf import PFTracker
from .pfpso import PFPSOTracker
from .pso import PSOTracker
from .batch import BatchTracker

ALGORITHMS = {"pf": PFTracker, "pso": PSOTracker, "pfpso": PFPSOTracker, "apf": APFTracker}


def Tracker(body, cameras, algorithm: str = "pfpso", particles: int | None = None, iterations: int | None = None,
            swarms: int | None = None, seed: int = 0, device=None, **tuning) -> TrackerBase:
    """Make a tracker. ``iterations``/``swarms`` apply to PSO/PF-PSO (PSO uses one swarm unless given);
    ``swarms`` defaults to 4 for PF-PSO and 1 for PSO; APF takes ``layers`` (default 5); PF ignores both.
    ``particles`` / ``iterations`` not given: :func:`clpfpso.trackers.base.default_split` (PF-PSO 100 x 30,
    PSO 300 x 10, PF and APF 300 particles)."""
    from ..errors import InputError
    algo = algorithm_key(algorithm)
    cls = ALGORITHMS.get(algo)
    if cls is None:
        raise InputError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}",
                         field="algorithm")
    particles, iterations = default_split(algo, particles, iterations)
    if algo in ("pf", "apf"):  # no PSO iterations or swarms
        return cls(body, cameras, particles=particles, iterations=1, swarms=1, seed=seed, device=device, **tuning)
    if swarms is None:
        swarms = 4 if algo == "pfpso" else 1
    return cls(body, cameras, particles=particles, iterations=iterations, swarms=swarms, seed=seed, device=device,
               **tuning)


def track(sequence, **kw):
    """Track a whole sequence; see :func:`clpfpso.trackers.run.track`."""
    from .run import track as _track
    return _track(sequence, **kw)


__all__ = ["Tracker", "BatchTracker", "track", "Estimate", "ALGORITHMS", "default_split", "PFTracker", "PSOTracker", "PFPSOTracker", "APFTracker"]
