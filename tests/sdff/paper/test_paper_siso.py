"""The paper's SISO results reproduced by one command each (Fig. 3, Fig. 6, Table 1)."""

import json
import subprocess
import sys

import pytest

from sdff.paper import siso as paper_siso


def test_fig3_ordering_and_png(tmp_path):
    res = paper_siso.fig3(tmp_path)
    assert (tmp_path / "fig3.png").stat().st_size > 10_000
    r = res["results"]
    # single-rate ZOH is exact on-sample (eq. 8) but oscillates between samples (eq. 25)
    assert r["single_rate"]["rms_ek"] < 1e-12
    assert r["single_rate"]["rms_et"] > 1e-5
    # the multirate ZOH differentiator has the smallest continuous-time error (Fig. 3)
    assert r["multirate"]["rms_et"] < r["single_rate"]["rms_et"] < r["backward"]["rms_et"]


PAPER = {"G2": {"mrff": 1.81e-3, "lpff_model": 1.78e-1, "lpff_tuned": 2.20e-3},
         "G4": {"mrff": 4.65e-4, "lpff_model": 4.14e-3, "lpff_tuned": 8.35e-4}}  # Table 1


@pytest.fixture(scope="module")
def table1_paper():
    return paper_siso.table1("paper")


def test_table1_paper_reference_reproduces_the_four_ratios(table1_paper):
    """LPFF-model / MRFF and LPFF-tuned / MRFF for G2 and G4 within a factor 1.5 of Table 1."""
    res = table1_paper
    assert res["paper"] == PAPER
    for plant in ("G2", "G4"):
        for key in ("lpff_model", "lpff_tuned"):
            ours = res[plant][key] / res[plant]["mrff"]
            paper = PAPER[plant][key] / PAPER[plant]["mrff"]
            assert 1 / 1.5 <= ours / paper <= 1.5, (plant, key, ours, paper)
            entry = res["ratios"][f"{plant}_{key}_over_mrff"]
            assert entry["ours"] == pytest.approx(ours, rel=1e-12)
            assert entry["paper"] == pytest.approx(paper, rel=1e-12)
            assert entry["within_1.5x"] is True
    assert res["ratios"]["all_within"] is True
    assert res["ordering_matches_paper"] == {"G2": True, "G4": True}
    assert res["reference"]["name"] == "paper"


def test_table1_tuned_parameters_stay_physical(table1_paper):
    # the dominant physical parameters stay close to the model (k of G2, m1 + m2 of G4)
    th = table1_paper["theta"]
    assert th["G2"]["tuned"][0] == pytest.approx(4.0, rel=1e-2)
    assert th["G2"]["tuned"][2] == pytest.approx(4e-4, rel=0.2)
    assert th["G4"]["tuned"][0] == pytest.approx(4e-4, rel=1e-2)


def test_table1_steep_reference_still_available():
    """The earlier, steeper reference: same ordering, but G4 LPFF-tuned / MRFF is far above 1.8."""
    res = paper_siso.table1("steep")
    assert res["reference"]["name"] == "steep" and res["reference"]["v_max"] == 20.0
    for plant in ("G2", "G4"):
        v = res[plant]
        assert v["mrff"] < v["lpff_tuned"] < v["lpff_model"], (plant, v)
    g4 = res["ratios"]["G4_lpff_tuned_over_mrff"]
    assert g4["factor"] > 1.5 and g4["within_1.5x"] is False and res["ratios"]["all_within"] is False
    with pytest.raises(ValueError, match="reference must be one of"):
        paper_siso.table1("smooth")
    with pytest.raises(ValueError, match="missing"):
        paper_siso.table1({"distance": 1.0, "v_max": 5.0})


def test_table1_cli_prints_exactly_one_json_object():
    out = subprocess.run([sys.executable, "-m", "sdff.cli", "table1", "--reference", "steep", "--json"],
                         capture_output=True, text=True, check=True)
    obj = json.loads(out.stdout)
    assert set(obj["G2"]) == {"mrff", "lpff_model", "lpff_tuned"}
    assert set(obj["G4"]) == {"mrff", "lpff_model", "lpff_tuned"}
    assert obj["reference"]["name"] == "steep"
    assert set(obj["ratios"]) == {"G2_lpff_model_over_mrff", "G2_lpff_tuned_over_mrff",
                                  "G4_lpff_model_over_mrff", "G4_lpff_tuned_over_mrff", "all_within"}


def test_fig6_png(tmp_path):
    assert paper_siso.fig6(tmp_path).stat().st_size > 10_000
