"""The progress sink: a callback after every computed trial (e.g. the CLI's progress bar)."""

from __future__ import annotations

from typing import Callable

from hil.sinks.base import SINKS, CampaignInfo, TrialRecord

__all__ = ["ProgressSink"]


@SINKS.add("progress", "A callback progress(j, trials, summary) after every computed trial.")
class ProgressSink:
    """Calls ``progress(j, trials, summary)`` after every trial this run computes."""

    def __init__(self, progress: Callable[[int, int, dict], None]) -> None:
        self.progress = progress
        self.total = 0

    def start(self, info: CampaignInfo) -> None:
        self.total = info.trials
        start = getattr(self.progress, "start", None)  # a progress that shows units and the time left
        if callable(start):
            start(info)

    def trial(self, record: TrialRecord) -> None:
        if not record.replayed:
            self.progress(record.index, self.total, record.summary)

    def close(self, status: str, reason: str | None) -> str | None:
        return None
