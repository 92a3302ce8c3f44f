"""Campaign figures: the zoom, labels naming what differs, an aborted run that says why, no warnings."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.campaign.figures import campaign_figures, compare_labels, zoom_window
from sdff.paper.figstyle import PAPER_FIGURES, QUANTITY_STYLE, RMS_STYLE, paper_ref, run_style


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 400), peak=st.integers(0, 399), width=st.floats(0.01, 3.0))
def test_the_zoom_holds_the_largest_error_and_stays_inside_the_trial(n, peak, width):
    t = np.arange(n) / 1024.0
    e = np.zeros((n, 2))
    e[min(peak, n - 1), 1] = -3.0
    t0, t1 = zoom_window(t, e, width)
    assert t[0] <= t0 < t1 <= t[-1] + 1e-12
    if t[-1] - t[0] > width:
        assert t1 - t0 == pytest.approx(width)
        assert t0 - 1e-12 <= t[min(peak, n - 1)] <= t1 + 1e-12
    else:
        assert (t0, t1) == (t[0], t[-1])


def test_the_zoom_rejects_a_width_that_is_not_positive():
    with pytest.raises(ValueError, match="width must be > 0 s; got 0"):
        zoom_window(np.arange(4.0), np.zeros(4), 0)


def test_one_style_per_quantity_and_one_set_of_paper_figures():
    assert paper_ref("errors") == "cf. Figs. 11, 14, 17, 20"
    assert {k: v[0] for k, v in PAPER_FIGURES.items()} == {"errors": 11, "rms": 12, "parameters": 13}
    for q in QUANTITY_STYLE:  # same colour for a quantity in time series and RMS plots
        assert QUANTITY_STYLE[q]["color"] == RMS_STYLE[q]["color"] or q == "e(t) measured"
    assert run_style(1, "e[k]")["marker"] == QUANTITY_STYLE["e[k]"]["marker"] and run_style(1, "e[k]")["color"] == "C1"
    with pytest.raises(ValueError, match="kind must be one of errors, rms, parameters; got 'x'"):
        paper_ref("x")


def test_compare_labels_name_what_differs_between_the_runs():
    sc = {"structure": "full", "differentiator": "multirate", "profile": "ideal", "seed": 0,
          "reference": {"distance": 0.001}, "sensor": {"noise": 0.0, "quantization": 1e-6}}
    other = {**sc, "profile": "experiment", "reference": {"distance": 0.002}}
    rows = [{"run_dir": "a", "structure": "full", "differentiator": "multirate", "quantization": 1e-6, "scenario": s}
            for s in (sc, other)]
    assert compare_labels(rows) == ["full/multirate profile=ideal distance=0.001",
                                    "full/multirate profile=experiment distance=0.002"]


def test_an_aborted_run_says_why_and_draws_without_warnings(tmp_path, monkeypatch):
    import matplotlib.figure

    import hil.campaign.learn as hc
    import hil.loop.batch as batch
    from hil.campaign.scenario import resolve_scenario

    class Kicking(batch.EmulatorRunner):
        def run_trial(self, u_ff):
            return super().run_trial(u_ff * (2000.0 if self.trial_index == 1 else 1.0))

    monkeypatch.setattr(batch, "EmulatorRunner", Kicking)  # the in-process port of Setup.runner
    s = hc.run_campaign(resolve_scenario(None, {"trials": 3, "initial": "model"}), tmp_path / "r", figures=False)
    assert s["status"] == "aborted"
    texts = []
    orig = matplotlib.figure.Figure.text

    def spy(self, x, y, s, *a, **kw):
        texts.append(s)
        return orig(self, x, y, s, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "text", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paths = campaign_figures(tmp_path / "r")
    assert [p.name for p in paths] == ["errors.png", "rms.png", "parameters.png"]
    assert any(t.startswith("trial 1 aborted: stroke exceeded") for t in texts), texts


def test_figures_drawn_in_forked_children_equal_those_drawn_in_turn(tmp_path):
    """The parallel path (issue 34) writes the same PNGs, byte for byte, as the serial one."""
    import hashlib

    from hil.campaign.learn import run_campaign

    run_campaign({"trials": 2}, tmp_path / "run", figures=False)

    def digests():
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (tmp_path / "run" / "figures").glob("*.png")}

    serial = [p.name for p in campaign_figures(tmp_path / "run", parallel=False)]
    first = digests()
    forked = [p.name for p in campaign_figures(tmp_path / "run", parallel=True)]
    assert serial == forked == ["errors.png", "rms.png", "parameters.png"] and digests() == first


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 20000), seed=st.integers(0, 2**16))
def test_the_decimated_trace_keeps_every_extreme_in_time_order(n, seed):
    """Property of the min/max envelope: at most about MAX_POINTS points, times increasing, the global
    minimum and maximum kept (what the eye sees of the trace), every point one of the trace's own."""
    from hil.campaign.figures import MAX_POINTS, _decimated

    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1024.0
    y = np.cumsum(rng.standard_normal(n))
    td, yd = _decimated(t, y)
    assert td.size <= MAX_POINTS + MAX_POINTS // 2 and np.all(np.diff(td) >= 0)
    assert yd.max() == y.max() and yd.min() == y.min()
    idx = np.round(td * 1024.0).astype(int)
    np.testing.assert_array_equal(yd, y[idx])
