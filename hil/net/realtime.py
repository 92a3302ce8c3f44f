"""Real-time serving: what the process asks of the kernel, and whether the machine keeps its tick.

A served plant in real time (:mod:`hil.net.server`, :mod:`hil.net.scheduler`) owes its
controller one SENSOR packet per tick at the tick's deadline and one integrated tick per
COMMAND before the next deadline. On a general-purpose kernel two things stand between
the loop and its deadlines, and this module handles both:

* **What the process may ask for** (:class:`RealtimeOptions`, :func:`apply_realtime`): a
  real-time scheduling class and priority (``SCHED_FIFO`` / ``SCHED_RR`` through
  :func:`os.sched_setscheduler`: the loop preempts every ordinary process when its timer
  fires), locked memory (``mlockall(MCL_CURRENT | MCL_FUTURE)`` through libc: no page fault
  inside a tick), a set of CPUs (:func:`os.sched_setaffinity`: an isolated CPU keeps other
  work off the loop's core), and the cyclic garbage collector kept out of the tick loop
  (:func:`quiet_gc`: collected and frozen before the loop, off during it; the loop's
  steady state allocates no object it does not free, so nothing accumulates, which the
  tests check with :mod:`tracemalloc` on a clock they control). Each request that the
  kernel refuses is one line naming the missing permission (:class:`RealtimeRefused`);
  :attr:`Granted.report` states what the process got (and what the host is: PREEMPT_RT,
  isolated CPUs, frequency governors, the kernel's real-time throttling), for the server's
  start line and its statistics.
* **Whether the machine's physics keeps the tick** (:func:`measure_physics`,
  :func:`check_margin`): at start the server steps the machine's plant core
  (:meth:`hil.plant.core.PlantCore.tick`, the call the real-time loop makes once per tick)
  for a few short bursts and takes the fastest burst's cost per tick (the physics' own cost,
  which a real-time class gives it; the slower bursts are other processes' share of the
  CPU). The *margin* is the tick period over that cost: how many times faster than real time
  the physics runs. Below ``min_margin`` (default 2: the physics may take at most half of
  the tick, the other half is left for the command's arrival, the packets and the wake-up)
  real-time serving is refused (:class:`MarginRefused`, naming the missing factor). Lockstep
  serving needs no margin (the plant waits for its controller).

What no option here can give on a general-purpose kernel is a bound on the wake-up latency:
the kernel's own latency (``cyclictest``, ``scripts/bench_soak.py``) is the floor every
deadline sits on (docs/guide/real-time.md).
"""

from __future__ import annotations

import ctypes
import errno as _errno
import gc
import math
import os
import platform
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

__all__ = ["RealtimeOptions", "RealtimeRefused", "Granted", "apply_realtime", "quiet_gc", "parse_cpus",
           "format_cpus", "host_facts", "PhysicsCost", "measure_physics", "Margin", "MarginRefused",
           "check_margin", "DEFAULT_MIN_MARGIN", "POLICIES"]

#: Real-time scheduling policies by option value.
POLICIES: dict[str, str] = {"fifo": "SCHED_FIFO", "rr": "SCHED_RR"}

#: Default least margin (tick period over physics cost per tick) for real-time serving.
DEFAULT_MIN_MARGIN: float = 2.0

_MCL_CURRENT, _MCL_FUTURE = 1, 2
_POLICY_NAMES = {getattr(os, n): n for n in ("SCHED_OTHER", "SCHED_BATCH", "SCHED_IDLE", "SCHED_FIFO", "SCHED_RR")
                 if hasattr(os, n)}


class RealtimeRefused(PermissionError):
    """The kernel refused a real-time request: one line naming the option and the missing permission."""


class MarginRefused(ValueError):
    """The machine's physics is too slow for its tick in real time: one line naming the missing margin."""


# ---------------------------------------------------------------------- options
def parse_cpus(text: str, *, option: str = "--cpu") -> tuple[int, ...]:
    """A CPU list (``"1"``, ``"0,2"``, ``"2-3"``) as a sorted tuple of CPU numbers.

    Raises
    ------
    ValueError
        Naming ``option``, the expected form and the text received.
    """
    bad = ValueError(f"{option} must be a CPU list such as 1, 0,2 or 2-3 (CPU numbers >= 0); got {text!r}")
    if not isinstance(text, str) or not text.strip():
        raise bad
    cpus: set[int] = set()
    for part in text.split(","):
        lo, sep, hi = part.strip().partition("-")
        if not lo.isdigit() or (sep and not hi.isdigit()):
            raise bad
        a, b = int(lo), int(hi) if sep else int(lo)
        if b < a or b >= 4096:
            raise bad
        cpus.update(range(a, b + 1))
    return tuple(sorted(cpus))


def format_cpus(cpus: Any) -> str:
    """A CPU set as a short list: ``{0, 1, 2, 5}`` -> ``"0-2,5"``."""
    xs = sorted(int(c) for c in cpus)
    out: list[str] = []
    i = 0
    while i < len(xs):
        j = i
        while j + 1 < len(xs) and xs[j + 1] == xs[j] + 1:
            j += 1
        out.append(str(xs[i]) if i == j else f"{xs[i]}-{xs[j]}")
        i = j + 1
    return ",".join(out) or "none"


@dataclass(frozen=True)
class RealtimeOptions:
    """What a real-time loop (the server's tick loop, the project's client) asks for.

    Parameters
    ----------
    rt_priority : int or None
        Run under a real-time scheduling class at this priority (1..99 on Linux); None keeps
        the process's own class (normally ``SCHED_OTHER``).
    rt_policy : {"fifo", "rr"}
        The class: ``SCHED_FIFO`` (runs until it sleeps) or ``SCHED_RR`` (round robin among
        equal priorities). Used only with ``rt_priority``.
    mlock : bool
        Lock the process's memory, present and future (``mlockall``).
    cpus : tuple of int or None
        Run only on these CPUs (:func:`os.sched_setaffinity`); None keeps the affinity.
    gc_freeze : bool
        Keep the cyclic garbage collector out of the loop (:func:`quiet_gc`).
    min_margin : float
        Real time is refused below this margin (tick period / physics cost per tick);
        0 turns the refusal off (the margin is still measured and reported).
    """

    rt_priority: int | None = None
    rt_policy: str = "fifo"
    mlock: bool = False
    cpus: tuple[int, ...] | None = None
    gc_freeze: bool = True
    min_margin: float = DEFAULT_MIN_MARGIN

    def __post_init__(self) -> None:
        if self.rt_policy not in POLICIES:
            raise ValueError(f"rt_policy must be one of {tuple(POLICIES)}; got rt_policy={self.rt_policy!r}")
        if self.rt_priority is not None:
            p = self.rt_priority
            lo, hi = _priority_range(self.rt_policy)
            if isinstance(p, bool) or not isinstance(p, int) or not lo <= p <= hi:
                raise ValueError(f"rt_priority must be an integer in {lo}..{hi} ({POLICIES[self.rt_policy]}) or None; "
                                 f"got rt_priority={p!r}")
        for name in ("mlock", "gc_freeze"):
            if not isinstance(getattr(self, name), bool):
                raise TypeError(f"{name} must be a bool; got {name}={getattr(self, name)!r}")
        if self.cpus is not None:
            cpus = self.cpus
            if (not isinstance(cpus, (tuple, list, set, frozenset)) or not cpus
                    or any(isinstance(c, bool) or not isinstance(c, int) or c < 0 for c in cpus)):
                raise ValueError(f"cpus must be a non-empty set of CPU numbers >= 0 or None; got cpus={cpus!r}")
            object.__setattr__(self, "cpus", tuple(sorted(set(cpus))))
        m = self.min_margin
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not math.isfinite(m) or m < 0:
            raise ValueError(f"min_margin must be a finite number >= 0; got min_margin={m!r}")
        object.__setattr__(self, "min_margin", float(m))


def _priority_range(policy: str) -> tuple[int, int]:
    pol = getattr(os, POLICIES[policy], None)
    try:
        return os.sched_get_priority_min(pol), os.sched_get_priority_max(pol)
    except (AttributeError, TypeError, OSError):  # pragma: no cover - not Linux
        return 1, 99


# ---------------------------------------------------------------------- the host
def _read(path: str) -> str | None:
    try:
        return Path(path).read_text().strip()
    except OSError:
        return None


def _limit(which: str) -> int | None:
    """The soft resource limit ``RLIMIT_<which>`` (None: unlimited or unknown)."""
    try:
        import resource

        soft, _ = resource.getrlimit(getattr(resource, f"RLIMIT_{which}"))
    except (ImportError, AttributeError, OSError, ValueError):  # pragma: no cover
        return None
    return None if soft == getattr(resource, "RLIM_INFINITY", -1) else int(soft)


def host_facts() -> dict[str, Any]:
    """What the host offers a real-time loop (the checklist of docs/guide/real-time.md).

    Returns
    -------
    dict
        ``kernel`` (release and version string), ``preempt_rt`` (a PREEMPT_RT kernel:
        ``/sys/kernel/realtime`` or the version string), ``preemption`` (the version
        string's preemption model), ``isolated_cpus`` (``isolcpus=``, a CPU list such as
        ``"2-3"`` or ``"none"``), ``governors`` (the CPUs of each cpufreq scaling governor,
        ``{"performance": "0-3"}``; None without cpufreq), ``rt_throttling``
        (``sched_rt_runtime_us`` / ``sched_rt_period_us``: the share of each period real-time
        tasks may take), ``rtprio_limit`` and ``memlock_limit_kb`` (soft ``ulimit -r`` /
        ``-l``; None: unlimited), and ``allowed_cpus`` (the CPU list this process may run on).
    """
    uname = platform.uname()
    version = uname.version
    rt_flag = _read("/sys/kernel/realtime")
    preemption = next((w for w in ("PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT") if w in version.split()), "none")
    iso = _read("/sys/devices/system/cpu/isolated")
    by_gov: dict[str, list[int]] = {}
    for p in Path("/sys/devices/system/cpu").glob("cpu[0-9]*/cpufreq/scaling_governor"):
        g = _read(str(p))
        if g:
            by_gov.setdefault(g, []).append(int(p.parent.parent.name[3:]))
    rt_run, rt_per = _read("/proc/sys/kernel/sched_rt_runtime_us"), _read("/proc/sys/kernel/sched_rt_period_us")
    mem = _limit("MEMLOCK")
    try:
        allowed = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover
        allowed = list(range(os.cpu_count() or 1))
    return {
        "kernel": f"{uname.system} {uname.release} {version}",
        "preempt_rt": rt_flag == "1" or "PREEMPT_RT" in version,
        "preemption": preemption,
        "isolated_cpus": format_cpus(parse_cpus(iso)) if iso else "none",
        "governors": {g: format_cpus(c) for g, c in sorted(by_gov.items())} or None,
        "rt_throttling": (None if rt_run is None or rt_per is None
                          else {"runtime_us": int(rt_run), "period_us": int(rt_per)}),
        "rtprio_limit": _limit("RTPRIO"),
        "memlock_limit_kb": None if mem is None else mem // 1024,
        "allowed_cpus": format_cpus(allowed),
    }


def _locked_kb() -> int | None:
    """``VmLck`` of this process, kB (None where /proc does not say)."""
    text = _read("/proc/self/status") or ""
    for line in text.splitlines():
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    return None


# ---------------------------------------------------------------------- the requests
def _libc() -> Any:
    return ctypes.CDLL(None, use_errno=True)  # the process's own symbols: libc's mlockall


def _mlockall(flags: int) -> None:
    """``mlockall(flags)`` through libc; OSError(errno) on failure."""
    if _libc().mlockall(flags) != 0:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))


def _munlockall() -> None:
    _libc().munlockall()


def _errname(exc: OSError) -> str:
    return _errno.errorcode.get(exc.errno or 0, str(exc.errno)) if exc.errno else type(exc).__name__


@dataclass
class Granted:
    """What :func:`apply_realtime` got; :meth:`restore` gives it back.

    Attributes
    ----------
    report : dict
        ``scheduler`` (policy name and priority now), ``memory_locked`` (and ``locked_kb``),
        ``cpus`` (the CPU list the process runs on now), ``cpus_isolated`` (all of them
        isolated by ``isolcpus``), ``gc`` (``"frozen"`` or ``"on"``) and ``host``
        (:func:`host_facts`).
    """

    report: dict[str, Any]
    _undo: list[Callable[[], None]] = field(default_factory=list, repr=False)

    def restore(self) -> None:
        """Undo the requests in reverse order (dropping a real-time class needs no permission)."""
        while self._undo:
            try:
                self._undo.pop()()
            except OSError:  # pragma: no cover - best effort on the way out
                pass

    def summary(self) -> str:
        """One line: what the process got (``SCHED_FIFO 50, memory locked, CPU 1 (isolated), gc frozen``)."""
        r = self.report
        s = r["scheduler"]
        sched = f"{s['policy']} {s['priority']}" if s["policy"] in POLICIES.values() else f"{s['policy']} (no --rt-priority)"
        mem = "memory locked" if r["memory_locked"] else "memory not locked"
        cpus = r["cpus"]
        iso = " (isolated)" if r["cpus_isolated"] else " (not isolated)"
        host = r["host"]
        kern = "PREEMPT_RT kernel" if host["preempt_rt"] else f"{host['preemption']} kernel (not PREEMPT_RT)"
        plural = "s" if any(ch in cpus for ch in ",-") else ""
        return f"{sched}, {mem}, CPU{plural} {cpus}{iso}, gc {r['gc']}; {kern}"


def _scheduler_now() -> dict[str, Any]:
    try:
        pol = os.sched_getscheduler(0)
        prio = os.sched_getparam(0).sched_priority
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return {"policy": "unknown", "priority": 0}
    return {"policy": _POLICY_NAMES.get(pol, str(pol)), "priority": int(prio)}


def apply_realtime(options: RealtimeOptions) -> Granted:
    """Ask the kernel for what ``options`` name, for this process; what it got.

    The CPUs first (the process moves before it gets a class), then locked memory, then
    the scheduling class. If a request is refused, the requests already granted are undone
    and :class:`RealtimeRefused` names the option and the missing permission, e.g.
    ``--rt-priority 50 needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least 50 (ulimit -r;
    now 0); got EPERM``. The garbage collector is not touched here (:func:`quiet_gc`
    around the loop).

    Parameters
    ----------
    options : RealtimeOptions

    Returns
    -------
    Granted
        Its :attr:`~Granted.report` states what the process runs with now; call
        :meth:`~Granted.restore` when the loop ends.

    Raises
    ------
    RealtimeRefused
        One line per refused request (the first one refused).
    """
    if not isinstance(options, RealtimeOptions):
        raise TypeError(f"options must be a RealtimeOptions; got {type(options).__name__}")
    granted = Granted({})
    try:
        if options.cpus is not None:
            _set_cpus(options.cpus, granted)
        if options.mlock:
            _lock_memory(granted)
        if options.rt_priority is not None:
            _set_class(options.rt_policy, options.rt_priority, granted)
    except BaseException:
        granted.restore()
        raise
    facts = host_facts()
    cpus = parse_cpus(facts["allowed_cpus"])
    iso = set(parse_cpus(facts["isolated_cpus"])) if facts["isolated_cpus"] != "none" else set()
    granted.report = {
        "scheduler": _scheduler_now(),
        "memory_locked": bool(options.mlock),
        "locked_kb": _locked_kb(),
        "cpus": format_cpus(cpus),
        "cpus_isolated": set(cpus) <= iso,
        "gc": "frozen" if options.gc_freeze else "on",
        "host": facts,
    }
    return granted


def _unsupported(option: str, call: str) -> RealtimeRefused:
    return RealtimeRefused(f"{option} needs {call}, which this platform ({platform.system()}) does not offer")


def _set_cpus(cpus: tuple[int, ...], granted: Granted) -> None:
    if not hasattr(os, "sched_setaffinity"):
        raise _unsupported(f"--cpu {format_cpus(cpus)}", "os.sched_setaffinity")
    before = os.sched_getaffinity(0)
    want = format_cpus(cpus)
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as exc:
        name = _errname(exc)
        if exc.errno == _errno.EPERM:
            raise RealtimeRefused(f"--cpu {want} needs CAP_SYS_NICE (or a cpuset that holds CPU {want}); "
                                  f"got {name}") from None
        raise RealtimeRefused(f"--cpu {want} must name CPUs this process may run on ({format_cpus(before)}; "
                              f"see taskset -p and the container's cpuset); got {name}") from None
    granted._undo.append(lambda: os.sched_setaffinity(0, before))


def _lock_memory(granted: Granted) -> None:
    try:
        _mlockall(_MCL_CURRENT | _MCL_FUTURE)
    except OSError as exc:
        lim = _limit("MEMLOCK")
        now = "unlimited" if lim is None else f"{lim // 1024} kB"
        raise RealtimeRefused(f"--mlock needs CAP_IPC_LOCK or an RLIMIT_MEMLOCK above the process's memory "
                              f"(ulimit -l; now {now}); got {_errname(exc)}") from None
    granted._undo.append(_munlockall)


def _set_class(policy: str, priority: int, granted: Granted) -> None:
    if not hasattr(os, "sched_setscheduler"):
        raise _unsupported(f"--rt-priority {priority}", "os.sched_setscheduler")
    pol = getattr(os, POLICIES[policy])
    old_pol, old_prio = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    try:
        os.sched_setscheduler(0, pol, os.sched_param(priority))
    except OSError as exc:
        lim = _limit("RTPRIO")
        now = "unlimited" if lim is None else str(lim)
        opt = f"--rt-priority {priority}" + (f" --rt-policy {policy}" if policy != "fifo" else "")
        if exc.errno == _errno.EPERM:
            raise RealtimeRefused(f"{opt} needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {priority} "
                                  f"(ulimit -r; now {now}); got EPERM") from None
        raise RealtimeRefused(f"{opt}: the kernel refused {POLICIES[policy]} at priority {priority}; "
                              f"got {_errname(exc)}") from None
    granted._undo.append(lambda: os.sched_setscheduler(0, old_pol, os.sched_param(old_prio)))


@contextmanager
def quiet_gc(enabled: bool = True) -> Iterator[None]:
    """Keep the cyclic garbage collector out of the enclosed loop.

    Collects once, freezes what survives (:func:`gc.freeze`: the objects of the set-up
    are never traversed again) and turns automatic collection off until the block ends;
    then unfreezes and restores the collector's state. Reference counting still frees
    every object as usual: only cyclic garbage made inside the block waits for the next
    collection after it, and the served plant's tick loop makes none (tested).
    """
    if not enabled:
        yield
        return
    was = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        yield
    finally:
        gc.unfreeze()
        if was:
            gc.enable()


# ---------------------------------------------------------------------- the margin
@dataclass(frozen=True)
class PhysicsCost:
    """The measured cost of the machine's ticks.

    Attributes
    ----------
    machine : str
        The machine's name.
    tick_s : float
        Its tick period, s.
    ticks : int
        Ticks per burst.
    burst_s : tuple of float
        Wall-clock seconds per tick of each burst.
    """

    machine: str
    tick_s: float
    ticks: int
    burst_s: tuple[float, ...]

    @property
    def per_tick_s(self) -> float:
        """The cost per tick: the fastest burst (the physics' own cost)."""
        return min(self.burst_s)

    @property
    def median_s(self) -> float:
        """The median burst's cost per tick (what the CPU gave under the load of the moment)."""
        b = sorted(self.burst_s)
        n = len(b)
        return b[n // 2] if n % 2 else 0.5 * (b[n // 2 - 1] + b[n // 2])


def measure_physics(core: Any, *, bursts: int = 40, ticks: int = 8, warmup: int = 64,
                    clock: Callable[[], int] = time.perf_counter_ns) -> PhysicsCost:
    """Step the machine's plant core in short bursts and time them (the server does it at start).

    Starts a trial from rest (:meth:`PlantCore.start`; the server starts its first trial
    afterwards, so the measurement leaves nothing behind), runs ``warmup`` ticks, then
    ``bursts`` bursts of ``ticks`` ticks of zero current through :meth:`PlantCore.tick`, each
    timed by ``clock`` (nanoseconds). Many short bursts rather than one long one: on a
    loaded machine some of them run without being preempted, and the fastest is the
    physics' own cost (:attr:`PhysicsCost.per_tick_s`).

    Parameters
    ----------
    core : PlantCore
        The machine as the server will run it (its effects and sensor model included).
    bursts : int
        Number of timed bursts (>= 1).
    ticks : int
        Ticks per burst (>= 1).
    warmup : int
        Untimed ticks first (>= 0).
    clock : callable
        Nanosecond clock (tests pass one they control).

    Returns
    -------
    PhysicsCost
    """
    from sdff._validation import check_int

    bursts = check_int("bursts", bursts, minimum=1)
    n = check_int("ticks", ticks, minimum=1)
    warmup = check_int("warmup", warmup, minimum=0)
    zeros = [0.0] * int(core.n_actuators)
    core.start(0)
    step = core.tick
    for _ in range(warmup):
        step(zeros)
    out = []
    for _ in range(bursts):
        t0 = clock()
        for _ in range(n):
            step(zeros)
        out.append((clock() - t0) * 1e-9 / n)
    return PhysicsCost(str(core.machine.name), float(core.tick_s), n, tuple(out))


@dataclass(frozen=True)
class Margin:
    """The verdict of :func:`check_margin`.

    Attributes
    ----------
    machine : str
    tick_s, cost_s : float
        Tick period and physics cost per tick, s.
    margin : float
        ``tick_s / cost_s``: how many times faster than real time the physics runs.
    needed : float
        The least margin asked for (0: no refusal).
    ok : bool
        ``margin >= needed``.
    """

    machine: str
    tick_s: float
    cost_s: float
    margin: float
    needed: float
    ok: bool

    def line(self) -> str:
        """One line for the server's start message."""
        need = f"needs {self.needed:.2f}x" if self.needed else "no least margin (--min-margin 0)"
        return (f"physics {self.cost_s * 1e6:.1f} us per {self.tick_s * 1e6:.1f} us tick "
                f"(margin {self.margin:.2f}x, {need})")

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly fields (for the server's statistics)."""
        return {"machine": self.machine, "tick_s": self.tick_s, "physics_s_per_tick": self.cost_s,
                "margin": self.margin, "min_margin": self.needed, "ok": self.ok}


def check_margin(cost: PhysicsCost, min_margin: float = DEFAULT_MIN_MARGIN, *, refuse: bool = True) -> Margin:
    """Whether the machine's physics leaves ``min_margin`` of its tick (module docstring).

    Parameters
    ----------
    cost : PhysicsCost
        From :func:`measure_physics` (tests build one by hand).
    min_margin : float
        The least margin (>= 0); 0 accepts any machine.
    refuse : bool
        Raise :class:`MarginRefused` below the margin (else only report it).

    Returns
    -------
    Margin

    Raises
    ------
    MarginRefused
        One line: the machine, its tick, its cost, its margin, the margin asked for and the
        factor missing, and what to do instead.
    """
    if not isinstance(cost, PhysicsCost):
        raise TypeError(f"cost must be a PhysicsCost; got {type(cost).__name__}")
    if isinstance(min_margin, bool) or not isinstance(min_margin, (int, float)) or not min_margin >= 0 \
            or not math.isfinite(min_margin):
        raise ValueError(f"min_margin must be a finite number >= 0; got min_margin={min_margin!r}")
    c = cost.per_tick_s
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"the physics cost per tick must be a finite number > 0 s; got {c!r} "
                         f"(machine {cost.machine!r})")
    margin = cost.tick_s / c
    m = Margin(cost.machine, cost.tick_s, c, margin, float(min_margin), margin >= min_margin)
    if refuse and not m.ok:
        hz = 1.0 / cost.tick_s
        raise MarginRefused(
            f"machine {cost.machine!r} cannot be served in real time at its {hz:g} Hz tick: its physics costs "
            f"{c * 1e6:.1f} us per {cost.tick_s * 1e6:.1f} us tick, a margin of {margin:.2f}x where --min-margin "
            f"asks {min_margin:.2f}x ({min_margin / margin:.2f}x missing: the physics would have to run "
            f"{min_margin / margin:.2f}x faster); serve it in lockstep (--mode lockstep), on a faster CPU, "
            f"or lower --min-margin")
    return m
