"""The sweep's stop flag in a point: the watcher thread asks the scheduler, the campaign's thread only reads."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest

from hil.sweep.worker import StopSink, _Stopped


class _FakeEvent:
    """A distributed.Event stand-in: counts the questions, raises while 'the scheduler is lost'."""

    def __init__(self) -> None:
        self.flag = threading.Event()
        self.asked = threading.Event()
        self.lost = False

    def is_set(self) -> bool:
        self.asked.set()
        if self.lost:
            raise OSError("scheduler lost")
        return self.flag.is_set()


def _sink(every_s: float = 0.001) -> tuple[StopSink, _FakeEvent]:
    sink = StopSink(None, every_s=every_s)
    sink.event = _FakeEvent()
    return sink, sink.event


def test_the_watcher_raises_the_flag_and_the_campaign_stops_after_its_trial():
    sink, ev = _sink()
    rec = SimpleNamespace(replayed=False)
    sink.trial(rec)  # not set: the trial goes on
    sink.watch()
    ev.flag.set()
    sink._watcher.join(timeout=30)
    assert not sink._watcher.is_alive() and sink.is_set(throttled=True)
    sink.trial(SimpleNamespace(replayed=True))  # a replayed trial (resume) never stops
    with pytest.raises(_Stopped):
        sink.trial(rec)


def test_a_throttled_question_never_asks_the_scheduler():
    sink, ev = _sink()
    assert sink.is_set(throttled=True) is False and not ev.asked.is_set()
    assert sink.is_set() is False and ev.asked.is_set()  # unthrottled: asked now


def test_a_lost_scheduler_never_fails_the_campaign_and_close_ends_the_watcher():
    sink, ev = _sink()
    ev.lost = True
    sink.watch()
    assert ev.asked.wait(30)
    assert sink.is_set() is False and sink.is_set(throttled=True) is False
    assert sink.close("completed", None) is None
    sink._watcher.join(timeout=30)
    assert not sink._watcher.is_alive()


def test_without_an_event_nothing_is_watched():
    sink = StopSink(None)
    sink.watch()
    assert sink._watcher is None and sink.is_set() is False
