"""``sdff ilc-demo`` figures: trials counted from 0, SI units (m, rad), e(t) and e[k] in their own styles."""

from __future__ import annotations

import numpy as np

from sdff.paper.figstyle import QUANTITY_STYLE
from sdff.paper.ilc_demo import ilc_demo


def test_the_demo_figures_count_trials_from_0_in_si_units(tmp_path, monkeypatch):
    import matplotlib.axes

    drawn = []
    for name in ("plot", "semilogy"):
        orig = getattr(matplotlib.axes.Axes, name)

        def spy(self, *args, _orig=orig, **kw):
            drawn.append((self, kw, [np.asarray(x) for x in args if not isinstance(x, str)]))
            return _orig(self, *args, **kw)

        monkeypatch.setattr(matplotlib.axes.Axes, name, spy)
    out = ilc_demo("full", "multirate", trials=3, out_dir=tmp_path)
    rms = [(ax, kw, xs) for ax, kw, xs in drawn if "RMS" in str(kw.get("label"))]
    assert rms and all(list(xs[0]) == [0, 1, 2] for _, _, xs in rms)
    ylabels = {ax.get_ylabel() for ax, _, _ in drawn if ax.get_ylabel()}
    assert ylabels >= {"e_y [m]", "e_Rz [rad]", "RMS e_y [m]", "RMS e_Rz [rad]"}, ylabels
    np.testing.assert_allclose([xs[1] for _, kw, xs in rms if kw["label"].endswith("RMS e[k]")][0],
                               [t["rms_ek"]["y"] for t in out["trials"]])  # SI values, not um
    err = [kw for _, kw, _ in drawn if "trial 2" in str(kw.get("label"))]
    assert {kw["color"] for kw in err} == {QUANTITY_STYLE["e(t) true"]["color"], QUANTITY_STYLE["e[k]"]["color"]}
