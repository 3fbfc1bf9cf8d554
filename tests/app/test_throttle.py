"""The live view's rate cap: the first call is due, later ones wait out the period, force does not."""

from app.throttle import Throttle


def test_due_once_per_period_unless_forced():
    throttle = Throttle(hz=1e-3)  # a 1000-s period: nothing in this test waits it out
    calls = [throttle.due(), throttle.due(), throttle.due(force=True), throttle.due()]
    assert calls == [True, False, True, False]


def test_a_period_shorter_than_the_calls_is_always_due():
    throttle = Throttle(hz=1e9)
    assert all(throttle.due() for _ in range(5))
