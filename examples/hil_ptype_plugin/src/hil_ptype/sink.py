"""A campaign sink that appends one JSON line per trial to ``RUN_DIR/plugin_trials.jsonl``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any


class JsonLinesSink:
    """One JSON line per trial (its index and RMS errors) in the run folder's plugin_trials.jsonl."""

    def __init__(self) -> None:
        self.path: Path | None = None

    def start(self, info: Any) -> None:
        self.path = Path(info.run_dir) / "plugin_trials.jsonl"

    def trial(self, record: Any) -> None:
        line = {"trial": record.index, "rms_ek": record.summary.get("rms_ek"), "replayed": record.replayed}
        with open(self.path, "a") as fh:
            fh.write(json.dumps(line) + "\n")

    def close(self, status: str, reason: str | None) -> str | None:
        return None
