"""What a campaign tells its user: one line per trial without a terminal, what ran, where the figures are,
one Rerun hint that works here, a table whose units stay on the header line."""

from __future__ import annotations

import io

from click.testing import CliRunner

import hil.cli.main
from hil.cli.trial_progress import TrialProgress


def _t(y, aborted=False):
    return {"rms_ek": {"y": y, "rz": 2e-6}, "rms_et": {"y": y, "rz": 2e-6}, "aborted": aborted,
            "abort_reason": "stroke exceeded" if aborted else None}


def test_without_a_terminal_each_trial_gets_its_own_flushed_line():
    buf = io.StringIO()
    p = TrialProgress(buf, tty=False)
    for j in range(3):
        p(j, 3, _t(10.0 ** -j, aborted=j == 2))
    p.close()
    lines = buf.getvalue().splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["trial 0/2", "trial 1/2", "trial 2/2"]
    assert "ILC trials" not in buf.getvalue() and lines[2].endswith("ABORTED: stroke exceeded")


def test_a_campaign_says_what_ran_where_the_figures_are_and_once_how_to_open_it(tmp_path, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rrd = tmp_path / "r.rrd"
    res = CliRunner().invoke(hil.cli.main.main, ["campaign", "--trials", "2", "--differentiator", "backward",
                                                 "--out", str(tmp_path / "run"), "--rerun", f"save={rrd}"])
    assert res.exit_code == 0, res.stderr
    err, out = res.stderr, res.stdout
    assert [ln.split(":")[0] for ln in err.splitlines() if ln.startswith("trial ")] == ["trial 0/1", "trial 1/1"]
    assert "ran: full structure eq. (58), backward differentiator eq. (6)" in err
    assert f"figures: {tmp_path / 'run' / 'figures'}/ errors.png, rms.png, parameters.png" in err
    hints = [ln for ln in err.splitlines() if "rerun" in ln.lower() and str(rrd) in ln]
    assert len(hints) == 1 and "--serve-web" in hints[0] and "spawn" not in err
    header = out.splitlines()[1]
    assert header.split() == ["trial", "e[k]", "y", "[m]", "e(t)", "y", "[m]", "e[k]", "rz", "[rad]", "e(t)", "rz",
                              "[rad]"]
    assert out.splitlines()[2].split()[0] == "0"  # the data follow the header at once


def test_with_a_display_the_hint_is_the_native_viewer(monkeypatch):
    monkeypatch.setenv("DISPLAY", ":0")
    assert hil.cli.main.rerun_hint("x.rrd") == "open the recording: .venv/bin/rerun x.rrd"


def test_a_watchdog_trip_says_why_and_what_to_do():
    from hil.plant.safety import watchdog_reason

    text = watchdog_reason(0.05, 0.02, 100, 1 / 1024)
    assert text.startswith("watchdog: no valid command for 50.00 ms (limit 20.00 ms)")
    assert "missed its real-time deadlines" in text and "--mode lockstep" in text


def test_the_progress_line_fits_80_columns_with_the_time_left_for_six_axes():
    """A clock injected: three trials of 10 s each, then 7 to go -> 1:10 left; six axes elided to fit."""
    from types import SimpleNamespace

    from hil.cli.trial_progress import WIDTH

    now = iter([0.0, 10.0, 20.0, 30.0])
    buf = io.StringIO()
    p = TrialProgress(buf, tty=False, clock=lambda: next(now))
    axes = ("x", "y", "z", "rx", "ry", "rz")
    p.start(SimpleNamespace(axes=axes, axis_units=("m", "m", "m", "rad", "rad", "rad"), first_trial=0))
    for j in range(3):
        p(j, 10, {"rms_ek": dict(zip(axes, (1.234e-6, 4.5e-9, 0.0, 3e-7, 2e-15, 1e-3))), "aborted": False})
    lines = buf.getvalue().splitlines()
    assert all(len(ln) <= WIDTH for ln in lines), [len(ln) for ln in lines]
    assert lines[0].startswith("trial 0/9: e[k] x 1.23 µm, y 4.5 nm, z 0 m") and lines[0].endswith("| 1:30 left")
    assert lines[2].endswith("| 1:10 left") and "…" in lines[2]


def test_the_progress_line_redraws_in_place_on_a_terminal():
    buf = io.StringIO()
    p = TrialProgress(buf, tty=True, clock=iter([0.0, 5.0, 10.0]).__next__)
    for j in range(2):
        p(j, 2, _t(1e-6))
    p.close()
    out = buf.getvalue()
    assert out.count("\r") == 2 and out.endswith("\n") and out.count("\n") == 1
    assert all(len(seg.rstrip("\n")) < 80 for seg in out.split("\r")[1:])
