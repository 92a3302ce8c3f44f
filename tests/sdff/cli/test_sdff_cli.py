"""The sdff command and package start-up: lazy imports, --version, --help sentences."""

import json
import re
import subprocess
import sys
from importlib.metadata import version

import pytest

HEAVY = ("control", "scipy", "matplotlib")


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120)


def test_import_sdff_is_light_and_every_public_name_resolves():
    code = (
        "import sys, json, sdff\n"
        f"heavy = sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r})\n"
        "missing = [n for n in sdff.__all__ if not hasattr(sdff, n)]\n"
        "print(json.dumps({'heavy': heavy, 'missing': missing, 'all': sdff.__all__,"
        " 'dir_ok': set(sdff.__all__) <= set(dir(sdff))}))\n"
    )
    out = _run("-c", code)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["heavy"] == []  # import sdff itself pulls in none of them
    assert res["missing"] == []
    assert res["dir_ok"]
    assert len(res["all"]) == len(set(res["all"])) >= 40


def test_public_names_come_from_their_modules():
    import sdff
    from sdff import ilc, plants, trajectory

    assert sdff.run_ilc is ilc.run_ilc
    assert sdff.g4 is plants.g4
    assert sdff.plan_point_to_point is trajectory.plan_point_to_point
    with pytest.raises(AttributeError, match="module 'sdff' has no attribute 'nonexistent'"):
        sdff.nonexistent  # noqa: B018


def test_help_and_version_do_not_import_heavy_modules():
    code = (
        "import sys, runpy\n"
        "sys.argv = ['sdff', '--help']\n"
        "try:\n    runpy.run_module('sdff.cli.commands', run_name='__main__')\nexcept SystemExit:\n    pass\n"
        f"print('HEAVY', sorted(m for m in sys.modules if m.split('.')[0] in {HEAVY!r}))\n"
    )
    out = _run("-c", code)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().endswith("HEAVY []"), out.stdout[-300:]


def test_version_matches_package_metadata():
    out = _run("-m", "sdff.cli", "--version")
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f"sdff (sdff-hil) {version('sdff-hil')}"
    import sdff

    assert sdff.__version__ == version("sdff-hil")


def test_every_help_summary_is_a_whole_sentence():
    out = _run("-m", "sdff.cli", "--help")
    assert out.returncode == 0, out.stderr
    commands = out.stdout.split("Commands:")[1]
    # join wrapped lines: a summary continues on lines indented further than the names
    entries = re.findall(r"^  (\S+)\s+(.+?)(?=^  \S|\Z)", commands, flags=re.M | re.S)
    names = {n for n, _ in entries}
    assert names == {"demo", "fig3", "fig6", "ilc-demo", "table1"}
    for name, text in entries:
        summary = " ".join(text.split())
        assert summary.endswith(".") and not summary.endswith("Fig.") and "..." not in summary, (name, summary)
        assert summary[0].isupper() and len(summary.split()) >= 5, (name, summary)
