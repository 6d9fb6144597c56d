"""clpfpso: multi-camera 3D human pose tracking with PF, PSO and PF-PSO in OpenCL.

Public names are imported lazily so that ``import clpfpso`` stays cheap and a tool that only lists devices
does not pay for OpenCV or the trackers.
"""
from __future__ import annotations

import importlib

__version__ = "0.1.0"

_EXPORTS = {
    "list_devices": "clpfpso.device", "open_device": "clpfpso.device", "open_devices": "clpfpso.device",
    "Device": "clpfpso.device", "DeviceSet": "clpfpso.device", "DeviceError": "clpfpso.device",
    "BuildError": "clpfpso.device",
    "BodyModel": "clpfpso.body",
    "Camera": "clpfpso.camera", "load_calibration": "clpfpso.camera", "save_calibration": "clpfpso.camera",
    "CalibrationError": "clpfpso.camera",
    "FitnessEvaluator": "clpfpso.fitness",
    "Observation": "clpfpso.observe", "Observer": "clpfpso.observe",
    "load_sequence": "clpfpso.sequence", "Sequence": "clpfpso.sequence", "SequenceError": "clpfpso.sequence",
    "Tracker": "clpfpso.trackers", "track": "clpfpso.trackers",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'clpfpso' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__():
    return __all__
