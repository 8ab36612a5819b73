"""Spray-gun calibration (paper §3): scanned bursts and deposition videos -> a SprayProfile.

``calibrate_job`` is the ``paintcam calibrate`` command; the stages are ``scan`` (one sheet of bursts),
``video`` (deposition against time), ``cone`` (across distances and the profile), and ``synth`` makes
synthetic campaigns from a known gun.
"""

from __future__ import annotations

from .job import Calibration, calibrate, calibrate_job

__all__ = ["Calibration", "calibrate", "calibrate_job"]
