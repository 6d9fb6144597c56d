"""Fitness with the cameras spread over several devices (a DeviceSet: one context per device).

The tracker's particle state lives on the first device. Each evaluation copies the states to the host once,
sends them to every other device (non-blocking), lets every device evaluate its own cameras concurrently
(each evaluator's output is its partial sum ``sum_c f_cam / n_cameras``), reads the partial sums back and
adds them on the host in device order, and writes the total to the first device. This costs one host round
trip per evaluation, which is what the paper's one-camera-per-GPU layout costs too.

Cameras are assigned round-robin unless ``assignment`` (a device index per camera) is given.
"""
from __future__ import annotations

import numpy as np
import pyopencl as cl

from ..errors import InputError
from ..fitness import FitnessEvaluator

NDOF = 26


class MultiDeviceFitness:
    """Same interface as :class:`clpfpso.fitness.FitnessEvaluator` for the trackers."""

    def __init__(self, devices, body, cameras, *, size, max_particles: int, assignment=None, **kw):
        self.devices = list(devices)
        self.cameras = list(cameras)
        self.ncam = len(self.cameras)
        nd = len(self.devices)
        if assignment is None:
            assignment = [c % nd for c in range(self.ncam)]
        assignment = [int(a) for a in assignment]
        if len(assignment) != self.ncam or min(assignment) < 0 or max(assignment) >= nd:
            raise InputError(f"needs one device index in 0..{nd - 1} per camera, got {assignment}",
                             field="assignment")
        self.assignment = assignment
        self.max_particles = int(max_particles)
        self.parts = []  # (device, evaluator, camera indices, states buffer, out buffer)
        for d, dev in enumerate(self.devices):
            idx = [c for c in range(self.ncam) if assignment[c] == d]
            if not idx:
                continue
            ev = FitnessEvaluator(dev, body, [self.cameras[c] for c in idx], size=size,
                                  max_particles=self.max_particles, mean_over=self.ncam, camera_index=idx, **kw)
            self.parts.append((dev, ev, idx, dev.empty(self.max_particles * NDOF * 4),
                               dev.empty(self.max_particles * 4)))
        self.dev = self.devices[0]
        self._host_states = np.empty((self.max_particles, NDOF), np.float32)
        self._partial = [np.empty(self.max_particles, np.float32) for _ in self.parts]

    def describe(self) -> list:
        return [{"device": dev.name, "cameras": [self.cameras[c].name for c in idx]}
                for dev, _, idx, _, _ in self.parts]

    def set_observation(self, obs) -> None:
        for _, ev, _, _, _ in self.parts:
            ev.set_observation(obs)

    def set_colour_model(self, model) -> None:
        """The colour term's model for every device's evaluator (each computes its own cameras' planes)."""
        for _, ev, _, _, _ in self.parts:
            ev.set_colour_model(model)

    def set_camera_weights(self, weights) -> None:
        """Weights of all cameras (observation order); each device's evaluator takes its own cameras'."""
        w = np.asarray(weights, np.float32).reshape(-1)
        if w.shape != (self.ncam,):
            raise InputError(f"camera weights must be {self.ncam} values, got {weights!r}", field="camera_weights")
        for _, ev, idx, _, _ in self.parts:
            ev.set_camera_weights(w[list(idx)])

    def enqueue(self, states_buf, n: int, out_buf, wait_for=None):
        n = int(n)
        if n > self.max_particles:
            raise InputError(f"n = {n} is above max_particles ({self.max_particles})", field="n")
        hs = self._host_states[:n]
        cl.enqueue_copy(self.dev.queue, hs, states_buf, wait_for=wait_for)  # blocking
        reads = []
        for k, (dev, ev, _, d_states, d_out) in enumerate(self.parts):
            src = states_buf if dev is self.dev else d_states
            if dev is not self.dev:
                cl.enqueue_copy(dev.queue, d_states, hs, is_blocking=False)
            ev.enqueue(src, n, d_out)
            reads.append(cl.enqueue_copy(dev.queue, self._partial[k][:n], d_out, is_blocking=False))
        for e in reads:  # events of different contexts cannot be waited for together
            e.wait()
        total = self._partial[0][:n].copy()
        for p in self._partial[1:]:
            total += p[:n]
        return cl.enqueue_copy(self.dev.queue, out_buf, total, is_blocking=True)

    def evaluate(self, states) -> np.ndarray:
        states = np.ascontiguousarray(states, np.float32).reshape(-1, NDOF)
        total = np.zeros(len(states), np.float32)
        for _, ev, _, _, _ in self.parts:
            total += ev.evaluate(states)
        return total

    def evaluate_per_camera(self, states) -> np.ndarray:
        states = np.ascontiguousarray(states, np.float32).reshape(-1, NDOF)
        out = np.empty((len(states), self.ncam), np.float32)
        for _, ev, idx, _, _ in self.parts:
            out[:, idx] = ev.evaluate_per_camera(states)
        return out

    def render(self, states, outline: bool = False) -> np.ndarray:
        states = np.ascontiguousarray(states, np.float32).reshape(-1, NDOF)
        parts = [(idx, ev.render(states, outline=outline)) for _, ev, idx, _, _ in self.parts]
        n, _, H, W = parts[0][1].shape
        out = np.empty((n, self.ncam, H, W), np.uint8)
        for idx, r in parts:
            out[:, idx] = r
        return out
