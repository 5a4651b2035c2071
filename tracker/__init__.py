"""Ceiling-camera marker tracking (not built yet: see the tracker issue).

Will own: marker dictionaries and printable sheets, detection, the camera model
(pixel → floor at each marker's height), calibration, tracks and frame sources.
"""
