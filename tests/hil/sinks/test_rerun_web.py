"""Live ``serve`` mode in a real browser: a 2-trial campaign streams while headless Chromium watches.

A subprocess drives :class:`hil.sinks.rerun.RerunSink` with ``serve=PORT`` on synthetic trials
(as ``hil campaign --rerun serve`` will) and prints the web viewer's address on stderr; the test
opens that address in Chromium while the trials stream and polls screenshots until the views
show the series colours of :data:`hil.sinks.rerun.COLORS` (the viewer draws on one WebGL canvas,
so the screenshot is what can be read). It fails if no address is printed, the page never shows
the data, or Chromium / Playwright are missing (scripts/_setup.sh installs both).
"""

import importlib.util
import os
import re
import subprocess
import sys
import threading

import pytest

from support import ROOT, wait_for

from hil.sinks.rerun import COLORS

_spec = importlib.util.spec_from_file_location("rerun_browser", ROOT / "scripts" / "rerun_browser.py")
rb = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rb)

URL = re.compile(r"open (http://\S+)")
# saturated series colours that no part of the viewer's own chrome uses and that no other series
# covers (e[k] dots, both inputs); a legend dot is ~50 pixels, a drawn series many hundreds
DETECT = {k: COLORS[k] for k in ("e_k", "u_ff", "u_fb")}
MIN_PIXELS = 300


def _start(cmd: list[str], **kw) -> tuple[subprocess.Popen, list[str], threading.Thread]:
    """Start a serving process; its stderr lines are collected in the background."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, **kw)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: [lines.append(ln) for ln in proc.stderr], daemon=True)
    reader.start()
    return proc, lines, reader


def _printed_url(proc: subprocess.Popen, lines: list[str]) -> str:
    """The web viewer address the process prints on stderr (the event waited for)."""
    def printed():
        assert proc.poll() is None, f"the serving process ended early:\n{''.join(lines)}"
        return next((m.group(1) for ln in list(lines) if (m := URL.search(ln))), None)

    return wait_for(printed, "the web viewer's address on stderr", poll=0.1)


@pytest.mark.slow
def test_serve_streams_live_to_the_web_viewer(tmp_path):
    missing = rb.have_browser()
    if missing:
        pytest.fail(f"the browser test needs {missing}; run scripts/_setup.sh from scripts/test "
                    "(apt-get install -y chromium; .venv/bin/python -m pip install playwright)")
    from playwright.sync_api import sync_playwright

    web = rb.free_port(pair=True)  # the gRPC server takes web + 1
    proc, lines, reader = _start([sys.executable, str(ROOT / "scripts" / "rerun_synthetic.py"), "--rerun",
                                  f"serve={web}", "--trials", "2", "--pace", "1", "--linger", "900",
                                  "--go-on-stdin"], stdin=subprocess.PIPE)
    try:
        url = _printed_url(proc, lines)
        assert url.startswith(f"http://127.0.0.1:{web}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{web + 1}")
        with sync_playwright() as p:
            browser = rb.launch(p)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(url, timeout=180_000)
                # the viewer is there before the first trial: what it shows was streamed live
                assert not any(" sent" in ln for ln in lines)
                before = rb.color_pixels(page.screenshot(timeout=180_000), DETECT)  # no series yet
                proc.stdin.write("go\n")
                proc.stdin.flush()
                try:
                    png, counts = rb.wait_for_views(page, DETECT, min_pixels=MIN_PIXELS, timeout=480)
                except TimeoutError as exc:
                    (tmp_path / "last.png").write_bytes(getattr(exc, "png", b""))
                    pytest.fail(f"{exc} (screenshot {tmp_path / 'last.png'}); sink said:\n{''.join(lines)}")
            finally:
                browser.close()
        (tmp_path / "viewer.png").write_bytes(png)
        assert all(counts[k] - before[k] >= MIN_PIXELS for k in counts), (before, counts)
        assert any("trial 1 sent" in ln for ln in lines), "".join(lines)
        assert proc.poll() is None, "the sink stopped serving before its linger time"
    finally:
        rb.stop(proc)
        reader.join(timeout=10)


@pytest.mark.slow
def test_hil_campaign_rerun_serve_is_watched_in_the_browser(tmp_path):
    """The real command: `hil campaign --trials 2 --rerun serve=PORT`, watched in headless Chromium
    while it runs (it keeps serving after its last trial, so a viewer can always catch up)."""
    missing = rb.have_browser()
    if missing:
        pytest.fail(f"the browser test needs {missing}; run scripts/_setup.sh from scripts/test")
    from playwright.sync_api import sync_playwright

    web = rb.free_port(pair=True)
    proc, lines, reader = _start([sys.executable, "-m", "hil.cli", "campaign", "--trials", "2", "--duration",
                                  "1.5", "--no-figures", "--out", str(tmp_path / "run"), "--rerun", f"serve={web}"])
    try:
        url = _printed_url(proc, lines)
        with sync_playwright() as p:
            browser = rb.launch(p)
            try:
                page = browser.new_page(viewport={"width": 1400, "height": 900})
                page.goto(url, timeout=180_000)
                try:
                    png, counts = rb.wait_for_views(page, DETECT, min_pixels=MIN_PIXELS, timeout=480)
                except TimeoutError as exc:
                    (tmp_path / "last.png").write_bytes(getattr(exc, "png", b""))
                    pytest.fail(f"{exc} (screenshot {tmp_path / 'last.png'}); campaign said:\n{''.join(lines)}")
            finally:
                browser.close()
        assert all(counts[k] >= MIN_PIXELS for k in counts), counts
        assert proc.poll() is None, "the campaign stopped serving before its linger time"
    finally:
        rb.stop(proc)
        reader.join(timeout=10)
    from hil.campaign.runfolder import RunFolder

    assert RunFolder(tmp_path / "run").completed_trials() == [0, 1]
