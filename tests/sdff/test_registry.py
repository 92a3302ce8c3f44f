"""The one registry: entries registered next to their implementations, factories, lazy entries."""

import subprocess
import sys

import pytest

from sdff.registry import DIFFERENTIATORS, LEARNERS, STRUCTURES, Choice, Registry, check_choice, names


def test_the_registries_hold_the_implementations_in_the_cli_order():
    from sdff.differentiators import MultirateZOHDifferentiator, make_differentiator
    from sdff.structure import FeedforwardStructure, full_pairs

    assert names("differentiator") == ["multirate", "backward", "single_rate"]
    assert names("differentiator", campaign=True) == ["multirate", "backward"]
    assert names("structure") == ["diagonal", "full"] and names("learner") == ["basis", "lifted", "rational"]
    assert names("learner", campaign=True) == ["basis", "lifted"] and names("initial") == ["zero", "model"]
    assert DIFFERENTIATORS["multirate"].factory is MultirateZOHDifferentiator
    assert isinstance(make_differentiator("mr", 1 / 128), MultirateZOHDifferentiator)
    assert tuple(STRUCTURES.create("full", 2)) == tuple(full_pairs(2)) == FeedforwardStructure("full").pairs
    assert DIFFERENTIATORS["backward"].equation == "eq. (6)" and LEARNERS["basis"].equation == "eq. (44)"
    with pytest.raises(ValueError, match=r"^differentiator must be one of \['multirate', 'backward'\]; "
                                         r"got differentiator='single_rate'$"):
        check_choice("differentiator", "single_rate", campaign=True)
    with pytest.raises(ValueError, match="kind must be one of"):
        names("colour")


def test_a_registry_refuses_a_name_twice_and_builds_lazily():
    reg = Registry("widget", lazy={"late": "no.such.module"})
    reg.add("a", "An a.")(dict)
    with pytest.raises(ValueError, match="widget name must be unique; got 'a' registered twice"):
        reg.add("a", "Another a.")(list)
    assert reg.names() == ["a", "late"] and "late" in reg and reg.create("a", x=1) == {"x": 1}
    reg.register(Choice("plain", "No factory."))
    with pytest.raises(TypeError, match="plain choice without a factory"):
        reg.create("plain")
    with pytest.raises(ModuleNotFoundError):
        reg.get("late")


def test_listing_the_sinks_does_not_import_rerun():
    code = ("import sys; from hil.sinks import SINKS; print(sorted(SINKS.names()), 'rerun' in sys.modules); "
            "from hil.sinks.rerun import RerunSink; print(SINKS['rerun'].factory is RerunSink)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split("\n")[:2] == ["['progress', 'rerun', 'runfolder'] False", "True"]
