"""FrequencyStatus: diagnostic_updater's frequency status, and STALE when the input stops (no ROS graph)."""

from __future__ import annotations

from ici_msgs_shim.diagnostics import OK, STALE, WARN, FrequencyStatus


def ticks(status: FrequencyStatus, rate_hz: float, seconds: float, start: float = 0.0) -> float:
    for k in range(round(rate_hz * seconds)):
        status.tick(start + k / rate_hz)
    return start + seconds


def test_rate_within_bounds_too_low_and_too_high() -> None:
    status = FrequencyStatus(min_hz=8.0, max_hz=12.0, window_s=5.0)
    end = ticks(status, 10.0, 6.0)
    level, message, values = status.report(end)
    assert (level, message) == (OK, 'Desired frequency met')
    assert abs(float(values['Actual frequency (Hz)']) - 10.0) < 0.3  # 50 events in 5 s, +-1 at the window's edges
    assert values['Events since startup'] == 60
    slow = FrequencyStatus(min_hz=20.0)
    assert slow.report(ticks(slow, 10.0, 6.0))[:2] == (WARN, 'Frequency too low.')
    fast = FrequencyStatus(max_hz=5.0)
    assert fast.report(ticks(fast, 10.0, 6.0))[:2] == (WARN, 'Frequency too high.')
    unbounded = FrequencyStatus()
    assert unbounded.report(ticks(unbounded, 0.5, 20.0))[0] == OK


def test_tolerance_widens_the_bounds() -> None:
    status = FrequencyStatus(min_hz=10.5, tolerance=0.1)  # 10 Hz is within 10 % of 10.5
    assert status.report(ticks(status, 10.0, 6.0))[0] == OK


def test_no_input_yet_is_a_warning_and_stopped_input_is_stale() -> None:
    status = FrequencyStatus(window_s=5.0)
    assert status.report(0.0)[:2] == (WARN, 'No events recorded.')
    end = ticks(status, 10.0, 2.0)
    assert status.report(end)[0] == OK
    level, message, values = status.report(end + 5.5)
    assert level == STALE and 'the input stopped' in message and values['Events in window'] == 0
    status.tick(end + 6.0)  # input resumes
    assert status.report(end + 6.0)[0] == OK
