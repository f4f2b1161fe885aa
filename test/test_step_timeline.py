"""bench/step_timeline.py: the methods it times exist, and its analysis of a step's events."""

import importlib

from bench_script import load
from numpy.testing import assert_allclose

step_timeline = load('step_timeline')


def test_every_timed_method_exists():
    # A rename in a node would make the benchmark time nothing; here it fails loudly.
    for module, cls, method, _ in step_timeline.TRACED:
        assert callable(getattr(getattr(importlib.import_module(module), cls), method)), \
            (module, cls, method)
    names = [name for name, _ in step_timeline.PATH]
    assert names[0] == names[-1] == 'plant.publish_pose>'  # a step ends where the next starts


def synthetic_events(steps, long_step, preview_in_long_step):
    """Events of ``steps`` lockstep steps whose segment k lasts k + 1 us; one step is long."""
    events = {}
    at = 0
    for step in range(steps):
        for index, (name, _) in enumerate(step_timeline.PATH[:-1]):
            if index:
                at += index * 1000  # segment ``index`` ends at this event
            events.setdefault(name, []).append(at)
            leave = name[:-1] + '<'
            if name.endswith('>') and leave not in dict(step_timeline.PATH):
                events.setdefault(leave, []).append(at + 1)
        if step == long_step:
            if preview_in_long_step:
                events.setdefault('controller.reference>', []).append(at + 10)
                events.setdefault('controller.reference<', []).append(at + 20)
            at += 500_000  # the plant's period took 0.5 ms longer
        at += (len(step_timeline.PATH) - 1) * 1000
    # The side callbacks, 7 us each.
    events['controller.pose>'] = [0]
    events['controller.pose<'] = [7000]
    return {name: sorted(times) for name, times in events.items()}


def test_segments_of_synthetic_steps():
    steps = 2 * step_timeline.SKIP_STEPS + 101
    events = synthetic_events(steps, step_timeline.SKIP_STEPS + 50, True)
    result = step_timeline.segments(events)
    expected = {label: float(index) for index, (_, label) in
                enumerate(step_timeline.PATH[1:], start=1)}
    assert_allclose([result['path'][label] for label in expected], list(expected.values()))
    period = sum(expected.values())
    assert_allclose(result['median_period'], period)
    assert_allclose(result['mean_period'], period + 500.0 / 100)  # 100 periods, one long
    assert result['long_steps'] == 1
    assert result['long_with_reference'] == 1
    assert_allclose(result['long_excess_share'], 500.0 / (100 * period + 500.0))
    assert_allclose(result['calls']['controller.pose'], 7.0)
    assert_allclose(result['calls']['controller.reference'], 0.01)


def test_a_long_step_without_a_preview():
    steps = 2 * step_timeline.SKIP_STEPS + 101
    result = step_timeline.segments(synthetic_events(steps, step_timeline.SKIP_STEPS + 50,
                                                     False))
    assert result['long_steps'] == 1
    assert result['long_with_reference'] == 0
