"""docs/guide/udp-protocol.md is a client author's reference: the minimal client printed on the page
(the standard library only, no import of this project) is taken from the page and run against a
lockstep server of several machines, plain and with a secret; its readings equal the in-process
plant's. The page's table of packet sizes is evaluated for two layouts and compared with the
datagrams the server really sends."""

from __future__ import annotations

import re
import threading

import numpy as np
import pytest

from hil.loop.ports import CorePort
from hil.net import protocol as P
from hil.plant.core import PlantCore
from support import ROOT

PAGE = ROOT / "docs" / "guide" / "udp-protocol.md"
SECRET = b"0123456789abcdef-doc-client"


def _page_client() -> dict:
    """The page's minimal client: the python block that starts with its marker line, executed."""
    text = PAGE.read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    (code,) = [b for b in blocks if b.startswith("# minimal client of protocol version 3")]
    assert "import hil" not in code and "from hil" not in code  # written from the page, not from our code
    ns: dict = {}
    exec(compile(code, str(PAGE), "exec"), ns)
    return ns


class _Served:
    def __init__(self, machine: str, secret: bytes | None) -> None:
        from hil.net.server import PlantServer, ServerConfig

        self.srv = PlantServer(PlantCore(machine=machine), ServerConfig(mode="lockstep", port=0, secret=secret))
        self.th = threading.Thread(target=self.srv.serve_forever, daemon=True)
        self.th.start()

    def close(self) -> None:
        self.srv.stop()
        self.th.join(10)
        self.srv.close()


def _in_process(machine: str, periods: int) -> tuple[list, int]:
    port = CorePort(PlantCore(machine=machine))
    m = port.machine
    F, small = m.ticks_per_sample, 0.01 * m.current_limit
    port.start(0, capacity=periods * F)
    for _ in range(periods):
        port.hold([small] * m.n_actuators, F)
    return port.record().measured.tolist(), F


@pytest.mark.parametrize("machine, secret", [("flexible_beam", None), ("flexible_beam", SECRET),
                                             ("h_gantry", SECRET), (str(ROOT / "tests" / "machines" /
                                                                        "one_axis_stage"), None)],
                         ids=["beam-plain", "beam-sealed", "gantry-sealed", "stage-plain"])
def test_the_page_s_minimal_client_drives_a_served_machine_as_in_process(machine, secret):
    client = _page_client()
    srv = _Served(machine, secret)
    try:
        readings, status = client["run"](srv.srv.address, periods=4, secret=secret)
        stats = srv.srv.stats()
    finally:
        srv.close()
    want, _ = _in_process(machine, 4)
    np.testing.assert_array_equal(np.array(readings), np.array(want))
    assert status == P.Status.LOCKSTEP  # no trip, no clipping
    assert stats["drops_total"] == 0 and stats["packets"]["resets"] == 1
    assert stats["session"]["sessions"] == (1 if secret else 0)


def _size(expr: str, ns: int, na: int, n: int) -> int | None:
    """A size cell of the page's table (``32 + 8 (n_s + n_a)``) for a layout; None if not an expression."""
    e = expr.replace("n_s", "S").replace("n_a", "A")
    m = re.match(r"[0-9SAn+() ]+", e)
    body = m.group(0).strip() if m else ""
    while body and body.count("(") != body.count(")"):  # "16 + JSON", "10 + text": cut at the words
        body = body[:-1].strip()
    body = body.rstrip("+ (").strip()
    if not body:
        return None
    py = re.sub(r"([0-9n)])\s*\(", r"\1*(", body)  # 8 (...) -> 8*(...)
    py = re.sub(r"([0-9])\s+([SAn])", r"\1*\2", py)  # 8 A -> 8*A
    return eval(py, {"S": ns, "A": na, "n": n})  # noqa: S307 - the page's own arithmetic


def test_the_page_s_size_table_is_the_wire_s():
    text = PAGE.read_text()
    rows = dict(re.findall(r"^\| (\d+) \| [A-Z_ ()a-z:0-9]+ \| [a-z ->]+ \| ([^|]+) \|$", text, re.M))
    for ns, na in ((5, 3), (2, 1)):
        lay = P.Layout(ns, na)
        got = {
            P.SENSOR: len(P.pack_sensor(0, 1, 2, 3, 0.0, [0.0] * ns, [0.0] * na)),
            P.COMMAND: len(P.pack_command(1, 2, [0.0] * na)), P.HOLD: len(P.pack_hold(1, 2, 3, [0.0] * na)),
            P.SENSOR_BLOCK: len(P.pack_sensor_block(1, 2, 3, [(0, 0.0, [0.0] * ns, [0.0] * na)] * 4)),
            P.RESET: len(P.pack_reset(0, 1)), P.RELEASE: len(P.pack_release(0, 1)),
            P.HELLO: len(P.pack_hello(bytes(16))), P.CHALLENGE: P.HANDSHAKE_SIZE, P.BUSY: len(P.pack_busy(1, 0.0, 0.0)),
        }
        assert got[P.SENSOR] == lay.sensor_size and got[P.COMMAND] == lay.command_size
        for t, size in got.items():
            assert _size(rows[str(t)], ns, na, 4) == size, (t, rows[str(t)], size)
    sealed = P.seal(P.pack_reset(0, 1), type("Ch", (), {"sid": 1, "send_key": b"k", "next_counter": lambda self: 1})())
    assert len(sealed) == 16 + 44 and "(sealed: + 44)" in text
