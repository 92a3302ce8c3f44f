"""The Rerun sink on synthetic trials: spec parsing, .rrd round trip (paths, timelines, values)."""

import importlib.util
import math

import numpy as np
import pytest

from support import ROOT
import rerun.chunk as rrc

from hil.sinks.base import CampaignSink
from hil.sinks.rerun import TIMELINE, RerunSink, blueprint, parse_rerun_mode, web_viewer_url

_spec = importlib.util.spec_from_file_location("rerun_synthetic", ROOT / "scripts" / "rerun_synthetic.py")
synth = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(synth)


@pytest.mark.parametrize("spec, parsed", [
    (None, ("off", None)), ("off", ("off", None)), ("spawn", ("spawn", None)), ("connect", ("connect", None)),
    ("connect=rerun+http://h:1/proxy", ("connect", "rerun+http://h:1/proxy")), ("save=a/b.rrd", ("save", "a/b.rrd")),
    ("serve", ("serve", None)), ("serve=9090", ("serve", "9090")),
])
def test_parse_rerun_mode(spec, parsed):
    assert parse_rerun_mode(spec) == parsed


@pytest.mark.parametrize("spec", ["save", "save=", "serve=", "serve=abc", "serve=0", "serve=65535", "spawn=1", "web"])
def test_parse_rerun_mode_rejects(spec):
    with pytest.raises(ValueError):
        parse_rerun_mode(spec)


def test_web_viewer_url_encodes_the_grpc_address():
    assert web_viewer_url(9090, "rerun+http://127.0.0.1:9876/proxy") == \
        "http://127.0.0.1:9090/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A9876%2Fproxy"


def test_off_does_nothing_and_implements_the_protocol():
    info, recs = synth.synthetic_campaign(1)
    sink = RerunSink("off")
    assert isinstance(sink, CampaignSink) and not sink.enabled
    sink.start(info)
    sink.trial(recs[0])
    assert sink.close("completed", None) is None


def test_blueprint_builds():
    info, _ = synth.synthetic_campaign(1)
    assert blueprint(info, 2.0) is not None


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    info, recs = synth.synthetic_campaign(3)
    # trial 2 aborts half way: its rows after the abort are NaN
    a = recs[2].arrays
    for k in ("e", "e_fine", "e_fine_true", "r_fine", "y_fine", "u_ff", "u_fb"):
        a[k] = a[k].copy()
        a[k][len(a[k]) // 2:] = np.nan
    recs[2].summary.update(aborted=True, abort_reason="stroke limit")
    rrd = tmp_path_factory.mktemp("rr") / "campaign.rrd"
    sink = RerunSink(f"save={rrd}", recording_id="rt")
    sink.start(info)
    for r in recs:
        sink.trial(r)
    assert sink.close("aborted", "stroke limit") is None
    chunks = {}
    for ch in rrc.RrdReader(rrd).store().stream():
        chunks.setdefault(ch.entity_path, []).append(ch)
    return info, recs, chunks


def _column(chunks, path, comp):
    vals, times, trials = [], [], []
    for ch in chunks[path]:
        rb = ch.to_record_batch()
        if comp not in rb.schema.names:
            continue
        col = rb.column(comp).to_pylist()
        if TIMELINE not in rb.schema.names:
            continue  # the static style
        vals += col
        times += [t / 1e9 for t in rb.column(TIMELINE).cast("int64").to_pylist()]
        trials += rb.column("trial").to_pylist() if "trial" in rb.schema.names else [None] * len(col)
    return vals, np.array(times), trials


def test_rrd_entity_paths(recording):
    _, _, chunks = recording
    for p in ["/errors/y/e_t", "/errors/y/e_t_true", "/errors/y/e_k", "/errors/rz/e_t", "/signals/y/reference",
              "/signals/rz/output", "/inputs/F_y/u_ff", "/inputs/T_z/u_fb", "/rms/y/e_k", "/rms_log10/rz/e_t",
              "/rms_log10/y/e_t_true", "/theta/a21", "/theta/p12", "/theta_log10/a21", "/log/trials", "/beam",
              "/beam/shape", "/beam/reference", "/beam/sensors", "/beam/actuators",
              "/__properties/scenario", "/__properties/campaign", "/__properties/outcome"]:
        assert p in chunks, p
    # frozen parameters are recorded, but not in the log10 view's entities
    assert "/theta_log10/p12" not in chunks or not _column(chunks, "/theta_log10/p12", "Scalars:scalars")[0]


def test_rrd_signals_lie_end_to_end_on_campaign_time(recording):
    info, recs, chunks = recording
    T = 2.0
    vals, times, _ = _column(chunks, "/errors/y/e_t", "Scalars:scalars")
    vals = np.array([v[0] for v in vals])
    for j, r in enumerate(recs):
        a = r.arrays
        ok = np.isfinite(a["e_fine"][:, 0])
        sel = (times >= j * T) & (times < (j + 1) * T)
        np.testing.assert_allclose(times[sel], a["t_fine"][ok] + j * T, atol=2e-9)
        np.testing.assert_array_equal(vals[sel], 1e6 * a["e_fine"][ok, 0])  # the error views show um
    assert vals.size == 2 * 2048 + 1024  # trial 2 aborted half way: no NaN rows
    kv, kt, _ = _column(chunks, "/errors/rz/e_k", "Scalars:scalars")
    np.testing.assert_array_equal(np.array([v[0] for v in kv])[kt < T], 1e6 * recs[0].arrays["e"][:, 1])  # urad
    tv, _, _ = _column(chunks, "/errors/y/e_t_true", "Scalars:scalars")
    np.testing.assert_array_equal(np.array([v[0] for v in tv])[:2048], 1e6 * recs[0].arrays["e_fine_true"][:, 0])
    # the reference at the controller samples (a smooth polynomial: the same line, 1/8 of the rows)
    rv, rt, _ = _column(chunks, "/signals/y/reference", "Scalars:scalars")
    # one unit per quantity across the views: the reference and output in um as the errors
    np.testing.assert_array_equal(np.array([v[0] for v in rv])[rt < T], 1e6 * recs[0].arrays["r"][:, 0])
    np.testing.assert_allclose(rt[rt < T], recs[0].arrays["t"], atol=2e-9)


def test_rrd_per_trial_values_at_the_end_of_each_trial(recording):
    info, recs, chunks = recording
    T, tick = 2.0, info.tick
    vals, times, trials = _column(chunks, "/rms_log10/y/e_k", "Scalars:scalars")
    assert trials == [0, 1, 2]
    np.testing.assert_allclose(times, [j * T + T - tick for j in range(3)], atol=2e-9)
    np.testing.assert_allclose([v[0] for v in vals], [math.log10(1e6 * r.summary["rms_ek"]["y"]) for r in recs])
    raw, _, _ = _column(chunks, "/rms/rz/e_t", "Scalars:scalars")
    np.testing.assert_allclose([v[0] for v in raw], [1e6 * r.summary["rms_et"]["rz"] for r in recs])  # urad
    # against the trial number: the last bar chart holds one bar per trial, x = the trial index
    bars, _, tr = _column(chunks, "/rms_trials/y", "BarChart:values")
    last = bars[-1][0]  # a tensor: {"shape": [...], "buffer": {"F64": [...]}}
    values = np.asarray(next(iter(last["buffer"].values())) if isinstance(last.get("buffer"), dict)
                        else last["buffer"], dtype=float)
    assert tr == [0, 1, 2] and values.size == 3
    np.testing.assert_allclose(values, [math.log10(1e6 * r.summary["rms_et_true"]["y"]) for r in recs])
    a21, _, _ = _column(chunks, "/theta/a21", "Scalars:scalars")
    np.testing.assert_array_equal([v[0] for v in a21], [r.summary["theta"]["a21"] for r in recs])
    l21, _, tr = _column(chunks, "/theta_log10/a21", "Scalars:scalars")
    assert tr == [1, 2]  # theta = 0 in trial 0 has no logarithm
    np.testing.assert_allclose([v[0] for v in l21], [math.log10(abs(r.summary["theta"]["a21"])) for r in recs[1:]])
    texts, _, tr = _column(chunks, "/log/trials", "TextLog:text")
    assert tr[:3] == [0, 1, 2] and len(texts) == 4  # one per trial and the outcome
    assert texts[0][0].startswith("trial 0 | RMS e[k]: y ") and " µm, rz " in texts[0][0] and "a21=" in texts[0][0]
    assert "p12=" not in texts[0][0]  # frozen ones are not listed
    assert "aborted: stroke limit" in texts[2][0] and texts[3][0] == "campaign aborted: stroke limit"
    levels, _, _ = _column(chunks, "/log/trials", "TextLog:level")
    assert [lv[0] for lv in levels] == ["INFO", "INFO", "WARN", "WARN"]


def test_rrd_beam_is_a_line_strip_with_magnified_displacements(recording):
    info, recs, chunks = recording
    strips, times, _ = _column(chunks, "/beam/shape", "LineStrips3D:strips")
    P = recs[0].arrays["beam_points"]
    assert len(strips) == 3 * P.shape[0] and times[1] - times[0] == pytest.approx(info.Ts)
    first = np.array(strips[10][0])
    rest = P[0, info.beam_groups["beam"]]  # displacements from the rest position, magnified
    expect = rest + 100 * (P[10, info.beam_groups["beam"]] - rest)
    np.testing.assert_allclose(first, expect, rtol=1e-6, atol=1e-7)
    sens, _, _ = _column(chunks, "/beam/sensors", "Points3D:positions")
    assert len(sens[0]) == 5
    labels = [c for ch in chunks["/beam/sensors"] for c in
              (ch.to_record_batch().column("Points3D:labels").to_pylist()
               if "Points3D:labels" in ch.to_record_batch().schema.names else [])]
    assert labels == [["s1", "s2", "s3", "s4", "s5"]]


def test_serve_keeps_serving_after_the_campaign_until_the_user_stops_it(monkeypatch):
    """No fixed linger: the served campaign waits for Ctrl-C (the clock here is the test's)."""
    import io

    import hil.sinks.rerun as hr

    rb_spec = importlib.util.spec_from_file_location("rerun_browser", ROOT / "scripts" / "rerun_browser.py")
    rb = importlib.util.module_from_spec(rb_spec)
    rb_spec.loader.exec_module(rb)
    assert math.isinf(hr.SERVE_LINGER_S)
    info, recs = synth.synthetic_campaign(1)
    log = io.StringIO()
    sink = RerunSink(f"serve={rb.free_port(pair=True)}", log=log)
    sink.start(info)
    sink.trial(recs[0])
    clock = {"t": 0.0, "sleeps": 0}

    def sleep(s):
        clock["sleeps"] += 1
        clock["t"] += s
        if clock["t"] > 3600 * 24 * 7:  # a week of serving: the user presses Ctrl-C
            raise KeyboardInterrupt

    monkeypatch.setattr(hr.time, "sleep", sleep)
    monkeypatch.setattr(hr.time, "monotonic", lambda: clock["t"])
    assert sink.close("completed") is None
    assert clock["t"] > 3600 * 24 * 7 and "until you stop it (Ctrl-C)" in log.getvalue()
    assert log.getvalue().rstrip().endswith("stopped serving")


def test_connect_with_no_viewer_listening_says_so_at_once_and_goes_on(monkeypatch):
    """Before: the campaign ran 23 s and warned only at the end; now the probe answers before trial 0."""
    import io
    import socket

    import hil.sinks.rerun as hr

    with socket.socket() as s:  # a port nothing listens on (bound, never listening: refused at once)
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        info, recs = synth.synthetic_campaign(1)
        probes = []
        orig = hr._listening
        monkeypatch.setattr(hr, "_listening", lambda url, timeout_s: probes.append(timeout_s) or orig(url, timeout_s))
        log = io.StringIO()
        sink = RerunSink(f"connect=rerun+http://127.0.0.1:{port}/proxy", log=log)
        sink.start(info)
    assert probes == [hr.CONNECT_PROBE_S] and hr.CONNECT_PROBE_S <= 2.0
    assert "continuing without a viewer" in log.getvalue() and not sink.enabled
    sink.trial(recs[0])  # a no-op now
    assert sink.close("completed") is None
