"""The run-folder sink: every trial's arrays and its summary record go to the run folder.

Per trial, one group (:meth:`hil.campaign.runfolder.RunFolder.write_trial_group`):
``trials/trial_NNN.npz`` (atomic) and one line of ``trials.jsonl`` (append, O(1)), synced
once in the background while the next trial runs; ``summary.json`` is written by the
campaign at its start and end only.
"""

from __future__ import annotations

from hil.campaign.runfolder import RunFolder
from hil.sinks.base import SINKS, CampaignInfo, TrialRecord

__all__ = ["RunFolderSink"]


@SINKS.add("runfolder", "The run folder: every trial's arrays and record, written atomically.")
class RunFolderSink:
    """Writes each computed trial to the run folder (replayed trials are already there)."""

    def __init__(self, folder: RunFolder) -> None:
        self.folder = folder

    def start(self, info: CampaignInfo) -> None:
        return None

    def trial(self, record: TrialRecord) -> None:
        if record.replayed:
            return
        self.folder.write_trial_group(record.index, record.arrays, record.summary)

    def close(self, status: str, reason: str | None) -> str | None:
        return None
