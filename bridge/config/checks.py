"""Checks across sections: set-ups that every section accepts alone but that cannot work together.

They run on a :class:`Config` whose sections are each valid, so they compare real values.
"""

from __future__ import annotations

from .checker import Checker
from .schema import Config

HEADING_LOOP_LIMIT = 2.0
"""k1 · T_e must stay below this: the sampled heading error is multiplied by (1 - k1 T_e) each
period, so from 2 on it grows instead of shrinking (eq. 20b at the control period)."""


def check_setup(c: Checker, config: Config) -> None:
    """Add a problem for every impossible combination of sections in ``config``."""
    _check_controller(c, config)
    _check_markers(c, config)
    _check_camera_faults(c, config)


def _check_controller(c: Checker, config: Config) -> None:
    p, period = config.controller, config.control_period
    speed = config.formation.trajectory.speed
    if not speed < p.v_max:
        c.problem(
            "trajectory.speed",
            f"expected less than controller.v_max ({p.v_max} m/s), got {speed} m/s; "
            "the robots could never catch the main target (eq. 20a)",
        )
    if not p.k1 * period < HEADING_LOOP_LIMIT:
        c.problem(
            "controller.k1",
            f"expected k1 · control_period < {HEADING_LOOP_LIMIT:g}, got {p.k1} 1/s · {period} s = "
            f"{p.k1 * period:g}; the sampled heading loop diverges: lower k1 or control_period",
        )
    if not p.xi_rate * period < p.delta:
        c.problem(
            "controller.xi_rate",
            f"expected xi_rate · control_period < delta ({p.delta} m), got {p.xi_rate * period:g} m per period; "
            "R_c would grow past its cap R_I + delta in one step",
        )


def _check_markers(c: Checker, config: Config) -> None:
    camera = config.camera
    if config.pose_source == "camera" and camera is None:
        c.problem("camera", "missing; pose_source 'camera' needs a camera section")
    if camera is None:
        return
    from tracker.markers import get_dictionary

    size = int(get_dictionary(camera.dictionary).bytesList.shape[0])
    named = [(f"robots[{i}].marker", r.marker) for i, r in enumerate(config.robots)]
    named += [(f"obstacles[{i}].marker", m) for i, m in camera.obstacle_markers.items()]
    seen: dict[int, str] = {}
    for path, marker in named:
        if marker is None:
            c.problem(path, "missing; the camera identifies robots by their marker")
        elif marker >= size:
            c.problem(path, f"expected a marker id of {camera.dictionary} (0 to {size - 1}), got {marker}")
        elif marker in seen:
            c.problem(path, f"marker {marker} is already {seen[marker]}'s; every robot and obstacle needs its own")
        else:
            seen[marker] = path.removesuffix(".marker")


def _check_camera_faults(c: Checker, config: Config) -> None:
    simulation = config.simulation
    if simulation is None:
        return
    known = {r.marker for r in config.robots if r.marker is not None}
    known |= set(simulation.markers.values())
    known |= set(config.camera.obstacle_markers.values()) if config.camera else set()
    for i, fault in enumerate(simulation.camera_faults):
        marker = fault.get("marker")
        if marker is not None and marker not in known:
            c.problem(
                f"simulation.camera_faults[{i}].marker",
                f"expected one of the configured markers {sorted(known)}, got {marker}; the fault would do nothing",
            )
