"""One transport registry: ``udp://``, ``fmi://`` and a third-party scheme from another package's entry
point (group ``hil.transports``), installed here as a dist-info on a temporary ``sys.path`` entry,
reach the campaign and ``hil trial`` through the same code, without editing ``hil/``."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from hil.loop.conformance import check_port
from hil.loop.transports import TRANSPORTS, Transport, open_port, register_transport, transport, transport_scheme

PLUGIN = '''
"""A third-party transport: loopcore://MACHINE is the in-process plant core of MACHINE, reached
through the transport registry (what a rig's own transport would do over its own wire)."""

from hil.loop.ports import CorePort, Transport
from hil.plant.core import PlantCore


class LoopCoreTransport(Transport):
    """The plant core of loopcore://MACHINE, in this process."""

    def port(self, address, *, machine=None, **options):
        # the address names the machine the plant is; ``machine`` is what the caller expects
        return CorePort(PlantCore(machine=address.split("://", 1)[1], **options))
'''


@pytest.fixture
def plugin_path(tmp_path):
    """A package ``loopcore_transport`` with a dist-info declaring the entry point, on a path entry."""
    root = tmp_path / "site"
    (root / "loopcore_transport").mkdir(parents=True)
    (root / "loopcore_transport" / "__init__.py").write_text(textwrap.dedent(PLUGIN))
    dist = root / "loopcore_transport-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: loopcore-transport\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[hil.transports]\nloopcore = loopcore_transport:LoopCoreTransport\n")
    return root


@pytest.fixture
def installed(plugin_path, monkeypatch):
    """The plug-in importable in this process and its entry point listed by the registry."""
    monkeypatch.syspath_prepend(str(plugin_path))
    TRANSPORTS.reload_entry_points()
    yield plugin_path
    monkeypatch.undo()
    TRANSPORTS.reload_entry_points()


def test_the_library_s_transports_are_registry_entries_known_without_importing_them():
    names = TRANSPORTS.names()
    assert {"udp", "fmi"} <= set(names)
    assert transport_scheme(None) == "inprocess" and transport_scheme("udp://127.0.0.1:5555") == "udp"
    t = transport("udp://127.0.0.1:5555")
    assert isinstance(t, Transport) and t.scheme == "udp" and t.takes_secret
    assert transport("fmi://x.fmu").scheme == "fmi" and not transport("fmi").takes_secret
    with pytest.raises(ValueError, match=r"scheme must be one of \[.*'fmi'.*'udp'.*\] \(.*udp://\.\.\..*got 'tcp'"):
        transport("tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="plant must be an address SCHEME://"):
        transport_scheme("127.0.0.1:5555")


def test_a_third_party_transport_from_an_entry_point_is_listed_opened_and_checked(installed):
    assert "loopcore" in TRANSPORTS.names()
    assert "loopcore_transport" not in sys.modules  # listed by name, imported on first use
    t = transport("loopcore://flexible_beam")
    assert type(t).__name__ == "LoopCoreTransport" and t.scheme == "loopcore"
    port = open_port("loopcore://h_gantry")
    check_port(port)  # what the transport's author runs on their port
    from hil.model.machine import load_machine

    with pytest.raises(ValueError, match="must serve the machine 'flexible_beam': its actuators are"):
        t.open("loopcore://h_gantry", machine=load_machine("flexible_beam"))


def test_register_transport_takes_a_plain_port_factory_too():
    from hil.plant.core import PlantCore
    from hil.loop.ports import CorePort

    @register_transport("testfactory")
    def factory(address, **options):
        """A port factory as a transport (test only)."""
        return CorePort(PlantCore(**options))

    try:
        assert TRANSPORTS["testfactory"].summary == "A port factory as a transport (test only)."
        check_port(open_port("testfactory://x"))
    finally:
        TRANSPORTS._entries.pop("testfactory")


def _hil(args, env_path=None):
    env = dict(os.environ)
    if env_path is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(env_path), env.get("PYTHONPATH", "")])
    env.pop("HIL_SECRET_FILE", None)
    return subprocess.run([sys.executable, "-m", "hil.cli", *args], capture_output=True, text=True, env=env,
                          timeout=600)


def test_hil_trial_runs_on_a_third_party_transport_as_in_process(plugin_path):
    """The production path (``hil trial --plant``) goes through the registry: the plug-in's scheme,
    never named in ``hil/``, gives the trial of the in-process plant."""
    local = _hil(["trial", "--json"])
    plug = _hil(["trial", "--json", "--plant", "loopcore://flexible_beam"], plugin_path)
    assert local.returncode == 0 and plug.returncode == 0, (local.stderr, plug.stderr)
    a, b = json.loads(local.stdout), json.loads(plug.stdout)
    for key in ("rms_ek", "rms_et"):
        assert a[key] == b[key], key
    bad = _hil(["trial", "--plant", "loopcore://flexible_beam", "--secret-file", "/nonexistent"], plugin_path)
    assert bad.returncode == 2 and "takes none" in bad.stderr.strip().splitlines()[-1]
    missing = _hil(["trial", "--plant", "loopcore://flexible_beam"])  # not installed: one line, exit 2
    assert missing.returncode == 2 and "scheme must be one of" in missing.stderr and "Traceback" not in missing.stderr


def test_a_campaign_runs_on_a_third_party_transport_bit_for_bit(plugin_path, tmp_path):
    """``hil campaign --plant loopcore://...``: the campaign's set-up opens the plug-in's port through
    the registry (``Setup.runner``) and its trials equal the in-process campaign's bit for bit."""
    import numpy as np

    args = ["campaign", "--trials", "2", "--no-figures", "--json"]
    local = _hil([*args, "--out", str(tmp_path / "local")])
    plug = _hil([*args, "--out", str(tmp_path / "plug"), "--plant", "loopcore://flexible_beam"], plugin_path)
    assert local.returncode == 0 and plug.returncode == 0, (local.stderr, plug.stderr)
    for j in range(2):
        a = np.load(tmp_path / "local" / "trials" / f"trial_{j:03d}.npz")
        b = np.load(tmp_path / "plug" / "trials" / f"trial_{j:03d}.npz")
        for key in ("e", "e_fine", "u_ff", "currents"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    wrong = _hil([*args, "--out", str(tmp_path / "wrong"), "--plant", "loopcore://h_gantry"], plugin_path)
    assert wrong.returncode == 2 and "must serve the machine 'flexible_beam'" in wrong.stderr
    assert not (tmp_path / "wrong").exists()


def test_hil_trial_s_lost_plant_message_does_not_point_at_a_run_folder():
    """Before: ``hil trial`` losing its served plant said to continue with ``hil campaign --resume``,
    but a trial keeps no run folder. After: the trial's message says to run it again; a campaign's
    still points at --resume."""
    import click

    from hil.cli.checks import translate
    from hil.net import client  # noqa: F401 - translate maps ConnectionError once the client is loaded

    for sub, needle, absent in (("trial", "run it again", "--resume"), ("campaign", "hil campaign --resume", None)):
        ctx = click.Context(click.Group("hil"))
        ctx.invoked_subcommand = sub
        with ctx:
            err = translate(TimeoutError("no answer"))
        assert err is not None and err.exit_code == 5 and needle in err.message
        assert absent is None or absent not in err.message
