"""Fixtures shared by the whole suite."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

import pytest

from support import ROOT

# the design cache of the tests (and of the processes they start) is theirs, never the user's
_CACHE = tempfile.mkdtemp(prefix="hil-test-design-cache-")
os.environ["HIL_CACHE_DIR"] = _CACHE
atexit.register(shutil.rmtree, _CACHE, True)


@pytest.fixture(scope="session")
def paper():
    """The default set-up of the paper's section 6.2 and its nominal rigid-body feedforward."""
    from hil.campaign.setup import TrialSetup, nominal_theta

    s = TrialSetup.build()
    return s, s.structure.feedforward(s.Psi, nominal_theta(s.structure))


@pytest.fixture(scope="session", autouse=True)
def no_mujoco_log_in_the_checkout():
    """No test may leave MuJoCo's log file in the repository's folder."""
    before = (ROOT / "MUJOCO_LOG.TXT").exists()
    yield
    if not before:
        assert not (ROOT / "MUJOCO_LOG.TXT").exists(), "a test left MUJOCO_LOG.TXT in the checkout"


@pytest.fixture(autouse=True)
def figures_drawn_in_this_process(monkeypatch):
    """Campaign figures are drawn here, not in forked children: whether they fork depends on the load
    (``hil.campaign.figures._can_fork``), and a test must not. The forked path is tested on its own
    (``campaign_figures(..., parallel=True)``)."""
    import hil.campaign.figures as figures
    import hil.campaign.figworker as figworker

    monkeypatch.setattr(figures, "_can_fork", lambda: False)
    monkeypatch.setattr(figworker, "can_prefork", lambda: False)  # no figure process either (its own tests
    # run it in a fresh interpreter: tests/hil/campaign/test_figworker.py)


_START_DIR = os.getcwd()


@pytest.fixture(autouse=True)
def every_test_leaves_the_working_directory_as_it_found_it():
    """A test (or a library it drives: FMPy changes into an FMU's binary folder) that leaves the process
    in another folder, perhaps one already removed, fails here instead of breaking every later test
    that starts a process."""
    yield
    try:
        here = os.getcwd()
    except FileNotFoundError:
        here = None
    if here != _START_DIR:
        os.chdir(_START_DIR)
        pytest.fail(f"the test left the working directory at {here or 'a removed folder'}; it must stay "
                    f"{_START_DIR}")
