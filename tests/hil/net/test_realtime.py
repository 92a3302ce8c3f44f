"""Issue 35: real-time requests (class, memory, CPUs, the collector) and the machine's margin.

The kernel's answers are injected (``os.sched_setscheduler`` and friends replaced by functions
that raise or record), so the refusal paths run without dropping privileges and no test
process ever runs under a real-time class; the margin is decided on an injected measurement
and the allocation test runs the real-time loop on a clock the test controls. Nothing here
asserts how fast anything runs (scripts/bench_soak.py measures that).
"""

from __future__ import annotations

import errno
import gc
import json
import os
import tracemalloc

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.net import protocol as P
from hil.net import realtime as R
from hil.net import scheduler
from hil.net.server import PlantServer, ServerConfig, serve
from hil.plant.core import PlantCore
from hil.plant.io import ActuatorModel, SensorModel
from hil.plant.safety import SafetyLimits

OWNER = ("127.0.0.1", 40001)


class Clock:
    """A nanosecond clock the test advances."""

    def __init__(self, step_ns: int = 0) -> None:
        self.t = 10**12
        self.step = step_ns

    def __call__(self) -> int:
        self.t += self.step
        return self.t

    def advance(self, s: float) -> None:
        self.t += round(s * 1e9)


class Kernel:
    """Stand-ins for the scheduling syscalls: record the calls, raise where told."""

    def __init__(self, monkeypatch, *, sched=None, affinity=None, mlock=None) -> None:
        self.calls: list[tuple] = []
        self.policy, self.prio, self.cpus = os.SCHED_OTHER, 0, {0, 1}

        def setscheduler(pid, policy, param):
            self.calls.append(("sched", policy, param.sched_priority))
            if sched is not None:
                raise sched
            self.policy, self.prio = policy, param.sched_priority

        def setaffinity(pid, cpus):
            self.calls.append(("affinity", tuple(sorted(cpus))))
            if affinity is not None and tuple(sorted(cpus)) != (0, 1):
                raise affinity
            self.cpus = set(cpus)

        def mlockall(flags):
            self.calls.append(("mlockall", flags))
            if mlock is not None:
                raise mlock

        monkeypatch.setattr(os, "sched_setscheduler", setscheduler)
        monkeypatch.setattr(os, "sched_getscheduler", lambda pid: self.policy)
        monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(self.prio))
        monkeypatch.setattr(os, "sched_setaffinity", setaffinity)
        monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(self.cpus))
        monkeypatch.setattr(R, "_mlockall", mlockall)
        monkeypatch.setattr(R, "_munlockall", lambda: self.calls.append(("munlockall",)))


def _eperm():
    return PermissionError(errno.EPERM, "Operation not permitted")


# ---------------------------------------------------------------------- options
@pytest.mark.parametrize("kw, needle", [
    ({"rt_priority": 0}, "rt_priority must be an integer in 1..99"),
    ({"rt_priority": 100}, "got rt_priority=100"),
    ({"rt_priority": True}, "rt_priority"),
    ({"rt_policy": "deadline"}, "rt_policy must be one of ('fifo', 'rr')"),
    ({"cpus": ()}, "cpus must be a non-empty set"),
    ({"cpus": (-1,)}, "cpus must be"),
    ({"min_margin": -1.0}, "min_margin must be a finite number >= 0"),
    ({"min_margin": float("nan")}, "min_margin"),
    ({"mlock": 1}, "mlock must be a bool"),
])
def test_bad_options_are_named(kw, needle):
    with pytest.raises((ValueError, TypeError), match=None) as exc:
        R.RealtimeOptions(**kw)
    assert needle in str(exc.value)


@pytest.mark.parametrize("text, cpus", [("1", (1,)), ("0,2", (0, 2)), ("2-4,1", (1, 2, 3, 4)), (" 3 ", (3,))])
def test_cpu_lists_parse_and_format_back(text, cpus):
    assert R.parse_cpus(text) == cpus
    assert R.parse_cpus(R.format_cpus(cpus)) == cpus


@pytest.mark.parametrize("text", ["", "x", "1-", "3-1", "-2", "1,,2", "1.5"])
def test_bad_cpu_lists_are_refused(text):
    with pytest.raises(ValueError, match="--cpu must be a CPU list"):
        R.parse_cpus(text)


@given(st.sets(st.integers(0, 200), min_size=1))
def test_format_cpus_round_trips(cpus):
    assert set(R.parse_cpus(R.format_cpus(cpus))) == cpus


# ---------------------------------------------------------------------- the requests
def test_every_request_is_made_reported_and_undone(monkeypatch):
    k = Kernel(monkeypatch)
    g = R.apply_realtime(R.RealtimeOptions(rt_priority=50, mlock=True, cpus=(1,)))
    # the CPUs first, then the memory, then the class
    assert [c[0] for c in k.calls] == ["affinity", "mlockall", "sched"]
    assert k.calls[1] == ("mlockall", 3) and k.calls[2] == ("sched", os.SCHED_FIFO, 50)
    rep = g.report
    assert rep["scheduler"] == {"policy": "SCHED_FIFO", "priority": 50}
    assert rep["memory_locked"] is True and rep["cpus"] == "1" and rep["gc"] == "frozen"
    assert set(rep["host"]) >= {"preempt_rt", "isolated_cpus", "governors", "rt_throttling", "rtprio_limit"}
    assert g.summary().startswith("SCHED_FIFO 50, memory locked, CPU 1 (")
    g.restore()
    assert k.policy == os.SCHED_OTHER and k.prio == 0 and k.cpus == {0, 1}
    assert ("munlockall",) in k.calls


def test_nothing_asked_changes_nothing(monkeypatch):
    k = Kernel(monkeypatch)
    g = R.apply_realtime(R.RealtimeOptions(gc_freeze=False))
    assert k.calls == [] and g.report["scheduler"]["policy"] == "SCHED_OTHER" and g.report["gc"] == "on"
    assert "SCHED_OTHER (no --rt-priority), memory not locked, CPUs 0-1" in g.summary()


def test_rr_policy_is_asked_for(monkeypatch):
    k = Kernel(monkeypatch)
    R.apply_realtime(R.RealtimeOptions(rt_priority=7, rt_policy="rr")).restore()
    assert k.calls[0] == ("sched", os.SCHED_RR, 7)


def test_a_refused_class_names_the_permission_and_undoes_the_rest(monkeypatch):
    k = Kernel(monkeypatch, sched=_eperm())
    with pytest.raises(R.RealtimeRefused) as exc:
        R.apply_realtime(R.RealtimeOptions(rt_priority=50, mlock=True, cpus=(1,)))
    msg = str(exc.value)
    assert msg.startswith("--rt-priority 50 needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least 50 (ulimit -r; now ")
    assert msg.endswith("got EPERM") and "\n" not in msg
    # what was granted before the refusal is given back
    assert k.cpus == {0, 1} and ("munlockall",) in k.calls and k.policy == os.SCHED_OTHER


def test_a_refused_memory_lock_names_the_permission(monkeypatch):
    Kernel(monkeypatch, mlock=OSError(errno.ENOMEM, "Cannot allocate memory"))
    with pytest.raises(R.RealtimeRefused, match=r"^--mlock needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK above the "
                                                r"process's memory \(ulimit -l; now .*\); got ENOMEM$"):
        R.apply_realtime(R.RealtimeOptions(mlock=True))


@pytest.mark.parametrize("err, needle", [
    (OSError(errno.EINVAL, "Invalid argument"), "--cpu 5 must name CPUs this process may run on (0-1; "),
    (_eperm(), "--cpu 5 needs CAP_SYS_NICE"),
])
def test_a_refused_cpu_names_the_cause(monkeypatch, err, needle):
    Kernel(monkeypatch, affinity=err)
    with pytest.raises(R.RealtimeRefused) as exc:
        R.apply_realtime(R.RealtimeOptions(cpus=(5,)))
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_another_errno_is_named_too(monkeypatch):
    Kernel(monkeypatch, sched=OSError(errno.EINVAL, "Invalid argument"))
    with pytest.raises(R.RealtimeRefused, match=r"--rt-priority 9 --rt-policy rr: the kernel refused SCHED_RR at "
                                                r"priority 9; got EINVAL"):
        R.apply_realtime(R.RealtimeOptions(rt_priority=9, rt_policy="rr"))


def test_quiet_gc_freezes_and_restores():
    assert gc.isenabled()
    with R.quiet_gc():
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    assert gc.isenabled() and gc.get_freeze_count() == 0
    with R.quiet_gc(False):
        assert gc.isenabled()


# ---------------------------------------------------------------------- the margin
def _cost(per_tick_us, tick_s=1 / 1024, machine="m"):
    return R.PhysicsCost(machine, tick_s, 32, tuple(per_tick_us * 1e-6 * f for f in (1.5, 1.0, 3.0)))


def test_margin_is_the_tick_over_the_fastest_burst():
    c = _cost(100.0)
    assert c.per_tick_s == pytest.approx(100e-6, rel=1e-12) and c.median_s == pytest.approx(150e-6, rel=1e-12)
    m = R.check_margin(c, 2.0)
    assert m.ok and m.margin == pytest.approx((1 / 1024) / 100e-6, rel=1e-12)
    assert m.line() == "physics 100.0 us per 976.6 us tick (margin 9.77x, needs 2.00x)"


def test_a_slow_machine_is_refused_naming_the_missing_margin():
    """The H-gantry's shape: physics a little slower than its 8 kHz tick."""
    c = _cost(137.5, tick_s=1 / 8000, machine="h_gantry")
    with pytest.raises(R.MarginRefused) as exc:
        R.check_margin(c, 2.0)
    msg = str(exc.value)
    assert msg.startswith("machine 'h_gantry' cannot be served in real time at its 8000 Hz tick: its physics costs "
                          "137.5 us per 125.0 us tick, a margin of 0.91x where --min-margin asks 2.00x (2.20x "
                          "missing: the physics would have to run 2.20x faster)")
    assert "--mode lockstep" in msg and "\n" not in msg
    # reported, not refused, when asked so, or with no least margin
    assert not R.check_margin(c, 2.0, refuse=False).ok
    assert R.check_margin(c, 0.0).ok


@settings(max_examples=60)
@given(cost_us=st.floats(1e-2, 1e5), tick_us=st.floats(10.0, 1e5), need=st.floats(0.0, 100.0))
def test_refused_exactly_below_the_margin(cost_us, tick_us, need):
    c = R.PhysicsCost("m", tick_us * 1e-6, 8, (cost_us * 1e-6,))
    margin = (tick_us * 1e-6) / (cost_us * 1e-6)
    if margin >= need:
        assert R.check_margin(c, need).margin == pytest.approx(margin, rel=1e-12)
    else:
        with pytest.raises(R.MarginRefused, match=f"{need / margin:.2f}x missing"):
            R.check_margin(c, need)


@pytest.mark.parametrize("bad", [0.0, float("inf"), float("nan"), -1e-6])
def test_a_broken_measurement_is_an_error_not_a_margin(bad):
    with pytest.raises(ValueError, match="physics cost per tick must be a finite number > 0"):
        R.check_margin(R.PhysicsCost("m", 1e-3, 8, (bad,)), 2.0)


def test_measure_physics_times_bursts_of_core_ticks_on_the_injected_clock():
    class FakeCore:
        tick_s, n_actuators = 1 / 1024, 3
        machine = type("M", (), {"name": "fake"})()

        def __init__(self):
            self.started, self.ticks = 0, 0

        def start(self, i):
            self.started += 1

        def tick(self, c):
            assert c == [0.0, 0.0, 0.0]
            self.ticks += 1
            clock.advance(25e-6)  # each tick "costs" 25 us of the test's clock

    clock = Clock()
    core = FakeCore()
    cost = R.measure_physics(core, bursts=4, ticks=10, warmup=5, clock=clock)
    assert core.started == 1 and core.ticks == 5 + 4 * 10
    assert cost.machine == "fake" and cost.ticks == 10 and len(cost.burst_s) == 4
    assert all(b == pytest.approx(25e-6, rel=1e-9) for b in cost.burst_s)
    with pytest.raises(ValueError, match="bursts"):
        R.measure_physics(core, bursts=0)


def test_measure_physics_runs_the_real_core_and_leaves_a_fresh_trial_to_the_server():
    core = PlantCore()
    clock = Clock(step_ns=1000)
    cost = R.measure_physics(core, bursts=2, ticks=4, warmup=0, clock=clock)
    assert core.tick_index == 8 and len(cost.burst_s) == 2 and all(b > 0 for b in cost.burst_s)
    srv = PlantServer(core, ServerConfig(mode="lockstep", port=0))
    try:
        assert core.tick_index == 0 and core.faults == []
    finally:
        srv.close()


# ---------------------------------------------------------------------- serve()
class _Out:
    def __init__(self):
        self.text = ""

    def write(self, s):
        self.text += s

    def flush(self):
        pass


def _serve(monkeypatch, mode, opts, cost_us=30.0, during=None):
    calls = []

    def measure(core):
        calls.append(os.sched_getscheduler(0))  # the class the physics is timed in
        return _cost(cost_us, tick_s=core.tick_s, machine=core.machine.name)

    def loop(self):
        if during is not None:
            during(self)

    monkeypatch.setattr(PlantServer, "serve_forever", loop)
    out, err = _Out(), _Out()
    stats = serve(ServerConfig(mode=mode, port=0), PlantCore(), out=out, err=err, realtime=opts, measure=measure)
    return stats, calls, out.text, err.text


def test_serve_reports_what_it_got_and_the_margin(monkeypatch):
    k = Kernel(monkeypatch)
    seen = {}
    stats, calls, out, err = _serve(monkeypatch, "realtime", R.RealtimeOptions(rt_priority=50, mlock=True, cpus=(1,)),
                                    during=lambda s: seen.update(gc=gc.isenabled(), policy=k.policy,
                                                                 setup=s.stats()["realtime_setup"]))
    assert calls == [os.SCHED_FIFO]  # timed in the real-time class
    assert seen["gc"] is False and seen["policy"] == os.SCHED_FIFO  # inside the loop
    assert gc.isenabled() and k.policy == os.SCHED_OTHER and k.cpus == {0, 1}  # given back after it
    setup = stats["realtime_setup"]
    assert setup == seen["setup"]  # the STATS reply says the same as the exit report
    assert setup["scheduler"] == {"policy": "SCHED_FIFO", "priority": 50} and setup["cpus"] == "1"
    assert setup["margin"]["machine"] == "flexible_beam" and setup["margin"]["ok"]
    assert setup["margin"]["margin"] == pytest.approx((1 / 1024) / 30e-6)
    line = [ln for ln in err.splitlines() if ln.startswith("hil serve: real time: ")]
    assert line == [f"hil serve: real time: {R.Granted(setup).summary()}; physics 30.0 us per 976.6 us tick "
                    "(margin 32.55x, needs 2.00x)"]
    assert json.loads(out)["realtime_setup"] == json.loads(json.dumps(setup))
    assert json.loads(out)["realtime"]["histogram"] == {"bin_us": 1.0, "overflow_us": 20000.0, "counts": []}


def test_lockstep_needs_no_margin(monkeypatch):
    Kernel(monkeypatch)
    stats, calls, _, err = _serve(monkeypatch, "lockstep", R.RealtimeOptions(), cost_us=1e6)
    assert calls == [] and stats["realtime_setup"]["margin"] is None
    assert "no margin needed (lockstep)" in err


def test_serve_refuses_a_slow_machine_before_it_binds(monkeypatch):
    k = Kernel(monkeypatch)
    monkeypatch.setattr(PlantServer, "_open_socket", lambda *a: pytest.fail("bound a port"))
    with pytest.raises(R.MarginRefused, match="2.05x missing"):
        _serve(monkeypatch, "realtime", R.RealtimeOptions(rt_priority=50), cost_us=1000.0)
    # the physics was timed in the real-time class, which is given back with the refusal
    assert k.calls == [("sched", os.SCHED_FIFO, 50), ("sched", os.SCHED_OTHER, 0)] and k.policy == os.SCHED_OTHER


# ---------------------------------------------------------------------- the command line
def _cli(monkeypatch, args, cost_us=30.0):
    from hil.cli.main import main

    monkeypatch.setattr(R, "measure_physics", lambda core: _cost(cost_us, tick_s=core.tick_s,
                                                                   machine=core.machine.name))
    monkeypatch.setattr(PlantServer, "serve_forever", lambda self: None)
    return CliRunner().invoke(main, ["serve", "--port", "0", *args])


def test_cli_refusals_are_one_line_exit_2(monkeypatch):
    Kernel(monkeypatch, sched=_eperm(), mlock=OSError(errno.EPERM, "Operation not permitted"))
    res = _cli(monkeypatch, ["--rt-priority", "50"])
    assert res.exit_code == 2 and "listening" not in res.output
    assert res.output.strip().splitlines() == ["Error: --rt-priority 50 needs CAP_SYS_NICE or an RLIMIT_RTPRIO of "
                                               f"at least 50 (ulimit -r; now {R._limit('RTPRIO')}); got EPERM"]
    res = _cli(monkeypatch, ["--mlock"])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1 and "got EPERM" in res.output
    res = _cli(monkeypatch, ["--cpu", "1-"])
    assert res.exit_code == 2 and "--cpu must be a CPU list" in res.output
    res = _cli(monkeypatch, ["--rt-priority", "100"])
    assert res.exit_code == 2 and "--rt-priority" in res.output


def test_cli_refuses_a_slow_machine_and_min_margin_overrides(monkeypatch):
    Kernel(monkeypatch)
    res = _cli(monkeypatch, [], cost_us=700.0)
    assert res.exit_code == 2 and "listening" not in res.output
    assert len(res.output.strip().splitlines()) == 1 and "(1.43x missing" in res.output
    res = _cli(monkeypatch, ["--min-margin", "1.2"], cost_us=700.0)
    assert res.exit_code == 0, res.output
    assert "margin 1.40x, needs 1.20x" in res.output
    res = _cli(monkeypatch, ["--mode", "lockstep"], cost_us=1e5)
    assert res.exit_code == 0 and "no margin needed (lockstep)" in res.output


def test_cli_serves_with_every_option(monkeypatch):
    k = Kernel(monkeypatch)
    res = _cli(monkeypatch, ["--rt-priority", "60", "--rt-policy", "rr", "--mlock", "--cpu", "1", "--no-gc-freeze"])
    assert res.exit_code == 0, res.output
    assert ("sched", os.SCHED_RR, 60) in k.calls and ("affinity", (1,)) in k.calls and ("mlockall", 3) in k.calls
    assert "real time: SCHED_RR 60, memory locked, CPU 1 (" in res.output and "gc on" in res.output


# ---------------------------------------------------------------------- the client
def test_the_client_port_asks_reports_and_gives_back(monkeypatch):
    from hil.net.client import UdpPort

    k = Kernel(monkeypatch)
    srv = PlantServer(PlantCore(), ServerConfig(mode="lockstep", port=0))
    import threading

    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        port = UdpPort(srv.address, realtime=R.RealtimeOptions(rt_priority=40, cpus=(0,)))
        assert port.realtime_report["scheduler"] == {"policy": "SCHED_FIFO", "priority": 40} and port.quiet_gc
        port.close()
        assert k.policy == os.SCHED_OTHER and k.cpus == {0, 1}
        k2 = Kernel(monkeypatch, sched=_eperm())
        with pytest.raises(R.RealtimeRefused, match="--rt-priority 40 needs CAP_SYS_NICE"):
            UdpPort(srv.address, realtime=R.RealtimeOptions(rt_priority=40))
        assert k2.policy == os.SCHED_OTHER
    finally:
        srv.stop()
        t.join(5)
        srv.close()


# ---------------------------------------------------------------------- no allocation per tick
def test_the_realtime_tick_loop_keeps_nothing_per_tick(monkeypatch):
    """The real loop (scheduler.run_realtime) on a controlled clock, a command every tick:
    after a warm-up, 8,000 ticks leave no Python object and no byte behind (so with the
    collector off nothing accumulates, and with it on it would never be triggered)."""
    clock = Clock()
    core = PlantCore(sensor=SensorModel.ideal(), actuator=ActuatorModel(max_saturated_ticks=102),
                     safety=SafetyLimits(stroke=1.0))
    srv = PlantServer(core, ServerConfig(mode="realtime", port=0), clock=clock)
    srv._send = lambda data, addr: None
    srv.handle(P.pack_reset(0, 1), OWNER)
    marks = [5000, 9000, 17000]  # tracing starts at the first; the others are compared
    got = [[0, 0], [0, 0], [0, 0]]  # gc generation-0 count and traced bytes at the marks (preallocated)
    cmd = (0.001, -0.001, 0.0005)

    def service(s, timeout_s):
        i = s.core.tick_index
        if s.open and i in marks and not got[marks.index(i)][0]:
            j = marks.index(i)
            if j == 0:
                gc.collect()
                tracemalloc.start()
            got[j][0], got[j][1] = gc.get_count()[0] + 1, tracemalloc.get_traced_memory()[0]
        if s.open and s._cmd is None:
            s.handle(P.pack_command(s.epoch, s.tick, cmd), OWNER)
            clock.advance(30e-6)
        else:
            clock.advance(max(timeout_s, 1e-7))

    monkeypatch.setattr(scheduler, "service", service)
    monkeypatch.setattr(scheduler, "_set_timer_slack", lambda: None)
    was = gc.isenabled()
    gc.disable()
    try:
        scheduler.run_realtime(srv, clock() + 17001 * srv._tick_ns)
    finally:
        tracemalloc.stop()
        if was:
            gc.enable()
        srv.close()
    assert srv.counts["commands_applied"] >= 17000 and srv.stats_rec.missed_deadlines == 0
    _, (c0, m0), (c1, m1) = got
    assert c1 - c0 <= 2  # net GC-tracked objects made over 8,000 ticks (the tape rolls over twice)
    assert m1 - m0 < 800  # bytes still allocated over 8,000 ticks: well below one byte per tick


def test_the_client_commands_take_the_real_time_options(monkeypatch, tmp_path):
    """hil trial --plant udp://... --rt-priority: asked before the trial, stated, given back; refused
    in one line (exit 2) before the plant is contacted; refused without a served plant."""
    import threading

    from hil.cli.main import main

    res = CliRunner().invoke(main, ["trial", "--rt-priority", "40"])
    assert res.exit_code == 2 and "--rt-priority, --mlock and --cpu go with --plant udp://HOST:PORT" in res.output
    Kernel(monkeypatch, sched=_eperm())
    res = CliRunner().invoke(main, ["campaign", "--plant", "udp://127.0.0.1:9", "--rt-priority", "40",
                                    "--out", str(tmp_path / "run")])
    assert res.exit_code == 2 and res.output.strip().splitlines()[-1].startswith(
        "Error: --rt-priority 40 needs CAP_SYS_NICE") and not (tmp_path / "run").exists()
    k = Kernel(monkeypatch)
    srv = PlantServer(PlantCore(), ServerConfig(mode="lockstep", port=0))
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        res = CliRunner().invoke(main, ["trial", "--plant", srv.address, "--rt-priority", "40", "--cpu", "0",
                                        "--json"])
    finally:
        srv.stop()
        t.join(5)
        srv.close()
    assert res.exit_code == 0, res.output
    assert "real time (client): SCHED_FIFO 40, memory not locked, CPU 0 (" in res.stderr
    json.loads(res.stdout)  # stdout stays one JSON object
    assert ("sched", os.SCHED_FIFO, 40) in k.calls and k.policy == os.SCHED_OTHER and k.cpus == {0, 1}


def test_a_platform_without_the_calls_is_refused_in_one_line(monkeypatch):
    monkeypatch.delattr(os, "sched_setscheduler")
    monkeypatch.delattr(os, "sched_setaffinity")
    with pytest.raises(R.RealtimeRefused, match=r"^--rt-priority 5 needs os.sched_setscheduler, which this platform"):
        R.apply_realtime(R.RealtimeOptions(rt_priority=5))
    with pytest.raises(R.RealtimeRefused, match=r"^--cpu 0 needs os.sched_setaffinity"):
        R.apply_realtime(R.RealtimeOptions(cpus=(0,)))
