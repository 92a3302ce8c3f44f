"""``hil fmu export --out`` in a folder that refuses new files (issue 33: /proc/x.fmu was a traceback)."""

from __future__ import annotations

import os

import pytest
from click.testing import CliRunner

from hil.cli.main import main as hil_main


@pytest.mark.parametrize("out", ["/proc/x.fmu", "/proc/self/x.fmu"])
def test_export_into_a_folder_without_new_files_is_one_line_and_writes_nothing(out):
    if not os.path.isdir("/proc"):
        pytest.skip("no /proc here")
    res = CliRunner().invoke(hil_main, ["fmu", "export", "--out", out])
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert "--out" in res.stderr and out in res.stderr
    assert not os.path.exists(out)

