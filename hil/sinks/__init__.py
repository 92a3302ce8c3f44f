"""Campaign sinks: everything that receives a campaign's trials (run folder, Rerun, progress).

Sinks implement the small :class:`~hil.sinks.base.CampaignSink` protocol and receive plain
arrays and JSON-friendly dicts, never the physics engine.
"""

from __future__ import annotations

from hil.sinks.base import SINKS, CampaignInfo, CampaignSink, TrialRecord, make_sink
from hil.sinks.callback import ProgressSink
from hil.sinks.persist import RunFolderSink

__all__ = ["CampaignInfo", "CampaignSink", "TrialRecord", "ProgressSink", "RunFolderSink", "SINKS", "make_sink"]
