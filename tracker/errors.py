"""Errors of the tracker and of its calibration tool."""

from __future__ import annotations


class TrackerError(Exception):
    """Root of every error the tracker raises on purpose (bad files, bad frames, unknown markers)."""


class CalibrationError(TrackerError):
    """A calibration that cannot be trusted: too few views, too large an error; says what to do."""
