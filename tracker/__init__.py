"""Ceiling-camera marker tracking: detection, pixel → floor at each marker's height, tracks, calibration.

>>> from tracker.calibration import Calibration                       # doctest: +SKIP
>>> from tracker.pipeline import MarkerTracker
"""
