"""Issue 23: ``hil campaign --plant udp://...`` speaks the authenticated protocol, trusts nothing it
receives, and ends every plant or filesystem failure with a one-line error and an updated summary."""

from __future__ import annotations

import json
import socket
import threading

import numpy as np
import pytest
from click.testing import CliRunner

from support import served

from hil.cli.main import main
from hil.net import protocol as P

BEAM = P.Layout(5, 3)  # the beam's row layout: 5 sensors, 3 currents


SECRET = b"0123456789abcdef-campaign-secret"


def _secret(tmp_path, mode=0o600):
    f = tmp_path / "secret"
    f.write_bytes(SECRET + b"\n")
    f.chmod(mode)
    return f


def _campaign(tmp_path, *args, env=None):
    res = CliRunner().invoke(main, ["campaign", "--trials", "2", "--no-figures",
                                    "--out", str(tmp_path / "run"), *args], env=env)
    return res, res.output.strip().splitlines()


def _summary(tmp_path):
    return json.loads((tmp_path / "run" / "summary.json").read_text())


# ---------------------------------------------------------------------- 1. the campaign speaks v2
def test_a_campaign_runs_against_a_server_with_a_secret_and_equals_the_in_process_one(tmp_path):
    """Before: `hil campaign --plant` had no option for a key and exited 5 against a server
    with a secret. After: --secret-file (or HIL_SECRET_FILE) opens an authenticated session,
    and the trials equal the in-process campaign's bit for bit."""
    f = _secret(tmp_path)
    local = CliRunner().invoke(main, ["campaign", "--trials", "2", "--no-figures",
                                      "--out", str(tmp_path / "local")])
    assert local.exit_code == 0, local.output
    with served(tmp_path, "--mode", "lockstep", "--secret-file", str(f)) as srv:
        res, _ = _campaign(tmp_path, "--plant", srv.address, env={"HIL_SECRET_FILE": str(f)})
        no_key, lines = _campaign(tmp_path / "x", "--plant", srv.address)
        srv.stop()
    assert res.exit_code == 0, res.output
    for j in range(2):
        a = np.load(tmp_path / "local" / "trials" / f"trial_{j:03d}.npz")
        b = np.load(tmp_path / "run" / "trials" / f"trial_{j:03d}.npz")
        for key in ("e", "e_fine", "u_ff", "theta"):
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert no_key.exit_code == 5 and len(lines) == 1  # without the key: one line, no answer


def test_a_secret_file_readable_by_others_is_refused_on_the_client_too(tmp_path):
    f = _secret(tmp_path, 0o644)
    res, lines = _campaign(tmp_path, "--plant", "udp://127.0.0.1:9", "--secret-file", str(f))
    assert res.exit_code == 2 and "--secret-file" in lines[-1] and "group or others" in lines[-1]
    assert not (tmp_path / "run").exists()


# ---------------------------------------------------------------------- 5. a client that trusts nothing
class FakeServer:
    """A UDP 'plant server' that answers STATS with ``stats`` and RESET with a SENSOR of ``sensors``."""

    def __init__(self, stats, sensors=(0.0,) * 5):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.2)
        self.address = P.format_address(*self.sock.getsockname())
        self.stats, self.sensors, self.stop = stats, sensors, False
        self.th = threading.Thread(target=self.run, daemon=True)
        self.th.start()

    def run(self):
        while not self.stop:
            try:
                data, addr = self.sock.recvfrom(2048)
                pkt = P.decode(data, layout=BEAM)
            except (OSError, P.ProtocolError):
                continue
            if isinstance(pkt, P.StatsRequest):
                self.sock.sendto(P.pack_stats_reply(P.Status.LOCKSTEP, 0, pkt.nonce, self.stats), addr)
            elif isinstance(pkt, P.ResetPacket):
                self.sock.sendto(P.pack_sensor(P.Status.LOCKSTEP, 1, pkt.nonce, 0, 0.0, self.sensors, [0.0] * 3),
                                 addr)

    def close(self):
        self.stop = True
        self.th.join(5)
        self.sock.close()


@pytest.fixture(scope="module")
def true_config():
    """The configuration a real lockstep server reports for the default scenario."""
    from hil.net.server import PlantServer, ServerConfig

    srv = PlantServer(None, ServerConfig(mode="lockstep", port=0))
    try:
        return srv.stats()
    finally:
        srv.close()


@pytest.mark.parametrize("edit, needle", [
    (lambda s: s.pop("config"), "config must be a JSON object"),
    (lambda s: s["config"].update(tick_s=0), "config.tick_s must be a finite number"),
    (lambda s: s["config"].update(tick_s="fast"), "config.tick_s must be a finite number"),
    (lambda s: s["config"].update(n_actuators=2.5), "config.n_actuators must be an integer"),
    (lambda s: s["config"].update(max_hold_ticks=1000), "config.max_hold_ticks must be null or an integer"),
    (lambda s: s["config"]["actuator"].update(force_constant=1e300), "force_constant must be a finite number"),
    (lambda s: s["config"]["actuator"].update(current_limit=float("nan")), "current_limit must be a finite"),
    (lambda s: s.update(mode=None), "STATS mode must be"),
])
def test_a_server_with_a_bad_configuration_is_a_one_line_exit_5(tmp_path, true_config, edit, needle):
    """Before: a STATS reply without `config`, with wrong types or tick_s = 0 ended in a
    traceback (exit 1). After: one line naming the field, exit 5, before the run folder."""
    stats = json.loads(json.dumps(true_config))
    edit(stats)
    fake = FakeServer(stats)
    try:
        res, lines = _campaign(tmp_path, "--plant", fake.address)
    finally:
        fake.close()
    assert res.exit_code == 5 and len(lines) == 1 and needle in lines[0], res.output
    assert "Traceback" not in res.output


@pytest.mark.parametrize("value", [float("nan"), 1e300, -float("inf")])
def test_non_finite_readings_abort_the_run_with_the_reason_in_the_summary(tmp_path, true_config, value):
    """Before: NaN / inf sensor values ended `hil campaign` in a traceback and left
    summary.json at "running". After: exit 5, one line, the summary "aborted" with the reason."""
    fake = FakeServer(true_config, sensors=(0.0, value, 0.0, 0.0, 0.0))
    try:
        res, lines = _campaign(tmp_path, "--plant", fake.address)
    finally:
        fake.close()
    assert res.exit_code == 5 and len(lines) == 1 and "must hold finite readings" in lines[0], res.output
    summ = _summary(tmp_path)
    assert summ["status"] == "aborted" and "must hold finite readings" in summ["stop_reason"]


# ---------------------------------------------------------------------- 6. the run folder fails mid-run
def test_a_run_folder_that_becomes_unwritable_is_exit_4_with_the_path(tmp_path, monkeypatch):
    """Before: a PermissionError traceback, exit 1, summary "running". After: exit 4 naming
    the path, the summary "aborted" with the reason, and resume continues identically."""
    from hil.campaign.runfolder import RunFolder

    real = RunFolder.write_trial_group
    calls = {"n": 0}

    def failing(self, j, arrays, record, **kw):
        calls["n"] += 1
        if calls["n"] == 2:
            path = self.path / "trials" / f"trial_{j:03d}.npz"
            raise PermissionError(13, "Permission denied", str(path))
        return real(self, j, arrays, record, **kw)

    monkeypatch.setattr(RunFolder, "write_trial_group", failing)
    res, lines = _campaign(tmp_path)
    assert res.exit_code == 4, res.output
    errors = [line for line in lines if line.startswith("Error")]
    assert len(errors) == 1 and "trial_001.npz" in errors[0] and "Permission denied" in errors[0]
    assert "Traceback" not in res.output
    summ = _summary(tmp_path)
    assert summ["status"] == "aborted" and "trial_001.npz" in summ["stop_reason"]
    monkeypatch.setattr(RunFolder, "write_trial_group", real)
    again = CliRunner().invoke(main, ["campaign", "--resume", str(tmp_path / "run"), "--no-figures"])
    assert again.exit_code == 0, again.output
    ref = CliRunner().invoke(main, ["campaign", "--trials", "2", "--no-figures",
                                    "--out", str(tmp_path / "ref")])
    assert ref.exit_code == 0
    for j in range(2):
        a = np.load(tmp_path / "ref" / "trials" / f"trial_{j:03d}.npz")
        b = np.load(tmp_path / "run" / "trials" / f"trial_{j:03d}.npz")
        np.testing.assert_array_equal(a["e"], b["e"])


def test_hil_trial_runs_on_a_served_plant_with_a_secret(tmp_path):
    """`hil trial --plant --secret-file`: the default trial through an authenticated session
    equals the in-process one; a wrong secret is a one-line exit 5."""
    f = _secret(tmp_path)
    local = CliRunner().invoke(main, ["trial", "--json"])
    assert local.exit_code == 0, local.output
    with served(tmp_path, "--mode", "lockstep", "--secret-file", str(f)) as srv:
        res = CliRunner().invoke(main, ["trial", "--json", "--plant", srv.address, "--secret-file", str(f)])
        wrong = tmp_path / "wrong"
        wrong.write_bytes(b"another-secret-of-16-bytes")
        wrong.chmod(0o600)
        bad = CliRunner().invoke(main, ["trial", "--plant", srv.address, "--secret-file", str(wrong)])
        srv.stop()
    assert res.exit_code == 0, res.output
    a, b = json.loads(local.output), json.loads(res.output)
    assert a["rms_ek"] == b["rms_ek"] and a["rms_et"] == b["rms_et"]
    assert bad.exit_code == 5 and len(bad.output.strip().splitlines()) == 1 and "CHALLENGE" in bad.output


# ---------------------------------------------------------------------- issue 33: mistakes against a served plant
def test_mistakes_against_a_served_plant_end_in_one_line_and_write_nothing(tmp_path):
    """Before: ``--machine h_gantry`` against the beam's served plant was blamed on the sensor
    resolution (with a suggested fix that could not work), and ``--profile experiment`` against an
    ideal served plant left a half-written run folder. After: one line naming the real mismatch (the
    machine first, then the effects), exit 2, no run folder."""
    with served(tmp_path, "--mode", "lockstep") as srv:
        gantry, g_lines = _campaign(tmp_path / "g", "--plant", srv.address, "--machine", "h_gantry")
        exp, e_lines = _campaign(tmp_path / "e", "--plant", srv.address, "--profile", "experiment")
        srv.stop()
    assert gantry.exit_code == 2 and len(g_lines) == 1, gantry.output
    assert "serves the machine 'flexible_beam'" in g_lines[0] and "start hil serve --machine" in g_lines[0]
    assert "h_gantry" in g_lines[0] and "quantization" not in g_lines[0]
    assert exp.exit_code == 2 and len(e_lines) == 1, exp.output
    assert "realism effects must match" in e_lines[0] and "--profile" in e_lines[0]
    assert not (tmp_path / "g" / "run").exists() and not (tmp_path / "e" / "run").exists()


def test_an_exported_secret_file_does_not_break_in_process_commands(tmp_path):
    """Before: with ``HIL_SECRET_FILE`` exported (for the served plant), an ordinary in-process
    campaign exited 2 ("--secret-file goes with --plant"). After: the environment's file applies
    only where a plant takes a secret; given on the command line without one, it is still refused."""
    f = _secret(tmp_path)
    res, lines = _campaign(tmp_path, env={"HIL_SECRET_FILE": str(f)})
    assert res.exit_code == 0, res.output
    bad = CliRunner().invoke(main, ["trial", "--secret-file", str(f)])
    assert bad.exit_code == 2 and "takes none" in bad.output.strip().splitlines()[-1]


def test_a_client_of_an_older_protocol_is_refused_with_a_version_message(tmp_path):
    """A version-1 request (5 sensors, 3 currents on every reading, whatever the machine) is
    answered REFUSED, naming the versions: the new client reads it as one line."""
    with served(tmp_path, "--mode", "lockstep") as srv:
        host, port = srv.address[len("udp://"):].rsplit(":", 1)
        old = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        old.settimeout(5.0)
        v1_stats = b"HILB\x01\x04" + bytes(10)  # a version-1 STATS_REQUEST (16 bytes)
        old.sendto(v1_stats, (host, int(port)))
        ans = old.recv(2048)
        old.close()
        rc, stats, _ = srv.stop()
    assert len(ans) <= len(v1_stats) * 3
    ref = P.decode_refused(ans)
    assert (ref.lowest, ref.highest) == (3, 3) and ref.text == "protocol 3 needed; got 1 (upgrade)"
    assert stats["drops"]["bad_version"] == 1 and stats["packets"]["version_refusals"] == 1
    from hil.net.client import PlantClient, PlantVersionError

    c = PlantClient("udp://127.0.0.1:9")
    with pytest.raises(PlantVersionError, match="speaks protocol version 3 only"):
        c._check_refused(P.pack_refused("hil serve speaks protocol 3, got 1; upgrade the client", 64))
    c.close()
