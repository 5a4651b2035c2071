"""bridge.watch: stuck and oscillating robots, on synthetic (t, node, d, mode) sequences."""

from __future__ import annotations

import math

import pytest

from bridge.watch import Watch, WatchLimits

PERIOD = 0.02


def feed(watch: Watch, samples, robot: str = "1") -> list[tuple[float, str]]:
    """Feed (t, node, d, mode[, body]) samples; the (t, event) pairs raised."""
    events = []
    for t, node, d, mode, *body in samples:
        events += [(round(t, 3), what) for what in watch.step(robot, t, node, d, mode, *body)]
    return events


def times(start: float, stop: float) -> list[float]:
    return [start + k * PERIOD for k in range(round((stop - start) / PERIOD) + 1)]


def test_a_robot_that_stays_put_off_its_node_is_stuck_once_after_stuck_time():
    watch = Watch(WatchLimits())
    events = feed(watch, [(t, 0, 1.10, "stopped") for t in times(0.0, 30.0)])
    assert events == [(10.0, "stuck: 1.10 m from node 0, no progress for 10.0 s (stopped)")]
    assert watch.stuck_time("1", 30.0) == pytest.approx(30.0)  # counted from its last progress


def test_a_robot_closing_in_slowly_is_not_stuck():
    watch = Watch(WatchLimits())
    assert feed(watch, [(t, 0, 1.0 - 0.0015 * t, "attract") for t in times(0.0, 60.0)]) == []  # 1.5 mm/s


def test_the_way_back_after_a_detour_is_measured_from_where_the_detour_ended():
    """On its node (1.7 cm), a 6 s avoidance takes the robot 30 cm away; back in attraction it closes
    in from 12 cm to 2.4 cm over 4 s: progress, although never below where it left its node."""
    watch = Watch(WatchLimits())
    samples = [(t, 0, 0.017, "attract") for t in times(0.0, 13.0)]
    samples += [(t, 0, 0.017 + 0.05 * (t - 13.0), "avoid-repulsive") for t in times(13.02, 19.0)]
    samples += [(t, 0, max(0.024, 0.12 - 0.025 * (t - 19.0)), "attract") for t in times(19.02, 24.0)]
    assert feed(watch, samples) == []


def test_noise_is_not_progress():
    watch = Watch(WatchLimits())
    samples = [(t, 0, 0.5 + 0.004 * math.sin(7 * t), "avoid-repulsive") for t in times(0.0, 12.0)]
    assert [t for t, _ in feed(watch, samples)] == [10.0]


def test_time_on_the_node_without_a_node_or_unseen_does_not_count():
    watch = Watch(WatchLimits())
    samples = [(t, 0, 0.5, "attract") for t in times(0.0, 6.0)]
    samples += [(t, 0, 0.01, "attract") for t in times(6.02, 20.0)]  # on its node (within 2 cm)
    samples += [(t, None, math.nan, "stopped") for t in times(20.02, 40.0)]  # its node disappeared
    samples += [(t, 0, math.nan, "stopped") for t in times(40.02, 50.0)]  # not seen
    samples += [(t, 0, 0.5, "attract") for t in times(50.02, 59.0)]
    assert feed(watch, samples) == []
    assert feed(watch, [(t, 0, 0.5, "attract") for t in times(59.02, 61.0)]) == [
        (60.02, "stuck: 0.50 m from node 0, no progress for 10.0 s (attract)")
    ]


def test_a_new_node_starts_afresh():
    watch = Watch(WatchLimits())
    samples = [(t, 0, 0.5, "attract") for t in times(0.0, 8.0)] + [(t, 2, 0.5, "attract") for t in times(8.02, 17.0)]
    assert feed(watch, samples) == []


def test_progress_ends_an_episode_and_a_second_one_is_reported_again():
    watch = Watch(WatchLimits(stuck_time=5.0))
    samples = [(t, 1, 0.8, "stopped") for t in times(0.0, 7.0)]
    samples += [(t, 1, 0.8 - 0.05 * (t - 7.0), "attract") for t in times(7.02, 9.0)]  # 10 cm closer
    samples += [(t, 1, 0.7, "stopped") for t in times(9.02, 16.0)]
    events = feed(watch, samples)
    (first, what), (second, again) = events
    assert (first, what.split(",")[0]) == (5.0, "stuck: 0.80 m from node 1")
    assert second == pytest.approx(14.0, abs=0.03) and again.startswith("stuck: 0.70 m from node 1")
    # the first episode ran from 0 s to the first progress (1 cm closer, at 7.2 s); the second from 9 s on
    assert watch.stuck_time("1", 16.0) == pytest.approx(7.2 + (16.0 - 9.0), abs=0.05)
    assert watch.stuck_time("2", 16.0) == 0.0  # never fed


def test_switching_mode_more_than_n_times_in_the_window_is_oscillating_once_per_episode():
    watch = Watch(WatchLimits(oscillation_switches=10, oscillation_time=10.0))
    flip = [(t, 0, 0.01, "attract" if int(t / 0.5) % 2 == 0 else "avoid-attractive") for t in times(0.0, 20.0)]
    events = feed(watch, flip)
    assert events == [(5.5, "oscillating: 11 changes of mode or avoided body in 10 s (avoid-attractive)")]
    calm = [(t, 0, 0.01, "attract") for t in times(20.02, 30.0)]
    assert feed(watch, calm) == []
    assert [t for t, _ in feed(watch, [(t + 30.0, *rest) for t, *rest in flip])] == [35.5]


def test_an_avoided_body_that_alternates_every_period_is_oscillating():
    watch = Watch(WatchLimits())
    samples = [(t, 0, 0.3, "avoid-repulsive", f"robot {2 + k % 2}") for k, t in enumerate(times(0.0, 1.0))]
    assert feed(watch, samples) == [
        (0.42, "oscillating: 21 changes of mode or avoided body in 10 s (avoid-repulsive, robot 3)")
    ]


def test_ten_switches_in_a_window_are_allowed():
    watch = Watch(WatchLimits(oscillation_switches=10, oscillation_time=10.0))
    samples = [(t, 0, 0.01, "attract" if int(t) % 2 == 0 else "avoid-repulsive") for t in times(0.0, 10.5)]
    assert feed(watch, samples) == []  # a switch every second: 10 in any 10 s


def test_a_deliberate_hold_does_not_count_and_the_way_back_starts_where_it_ended():
    """20 s waiting in avoid-hold 12 cm from its node (more than stuck_time), then 8 s back in
    attraction closing in from 30 cm to 21 cm: never stuck (the hold is not counted, and the way back
    is measured from where the hold ended, not from the 12 cm before it)."""
    watch = Watch(WatchLimits())
    samples = [(t, 3, 0.12, "avoid-hold", "obstacles[0]") for t in times(0.0, 20.0)]
    samples += [(t, 3, 0.30 - 0.011 * (t - 20.0), "avoid-attractive", "obstacles[0]") for t in times(20.02, 28.0)]
    assert feed(watch, samples) == []
    assert watch.stuck_time("1", 28.0) == 0.0


def test_a_hold_longer_than_hold_time_is_stuck_and_says_it_was_holding():
    watch = Watch(WatchLimits(hold_time=30.0))
    samples = [(t, 0, 0.5, "attract") for t in times(0.0, 4.0)]
    samples += [(t, 3, 0.12, "avoid-hold", "obstacles[1]") for t in times(4.02, 40.0)]
    assert feed(watch, samples) == [(34.02, "stuck: 0.12 m from node 3, holding for 30.0 s (node unreachable)")]
    assert watch.stuck_time("1", 40.0) == pytest.approx(40.0 - 4.02)  # counted from the hold's start


def test_a_hold_then_no_progress_is_stuck_counted_from_the_end_of_the_hold():
    watch = Watch(WatchLimits())
    samples = [(t, 3, 0.12, "avoid-hold") for t in times(0.0, 20.0)]
    samples += [(t, 3, 0.25, "stopped") for t in times(20.02, 31.0)]
    assert feed(watch, samples) == [(30.02, "stuck: 0.25 m from node 3, no progress for 10.0 s (stopped)")]
