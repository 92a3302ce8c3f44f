"""Statistics of the served plant: packet and drop counters, faults, the tick-lateness histogram.

:class:`ServerStats` holds every counter the server reports (:meth:`PlantServer.stats`,
the STATS_REPLY and the JSON printed at exit). The lateness of the realtime ticks is kept
as a histogram of 1 us bins (plus an overflow bin), so that a STATS_REQUEST costs
microseconds, not a sort of every tick ever run; percentiles are exact to the bin.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ServerStats", "DROP_CAUSES", "PACKET_COUNTS"]

#: Drop counters, in the order the checks are made (see docs/served-plant.md).
DROP_CAUSES: tuple[str, ...] = (
    "malformed", "bad_version", "unauthenticated", "unknown_session", "bad_auth", "replay", "unknown_type",
    "unexpected_type", "non_finite", "no_session", "foreign_peer", "stale_epoch", "bad_hold", "duplicate", "late",
    "future", "rate_limited", "locked_out", "hello_rate",
)

#: Packet counters.
PACKET_COUNTS: tuple[str, ...] = (
    "received", "sent", "sensor_sent", "commands_applied", "holds_applied", "commands_overridden", "resets",
    "duplicate_resets", "clears", "foreign_resets", "foreign_clears", "foreign_commands", "releases",
    "leases_expired", "takeovers", "lockouts", "heat_trips", "stats_requests", "stats_replies", "busy_replies",
    "busy_suppressed", "version_refusals",
    "handshakes", "retransmissions", "send_errors", "recv_errors", "budget_exhausted_ticks")


class ServerStats:
    """The counters of a :class:`hil.net.server.PlantServer`.

    Parameters
    ----------
    jitter_range : float
        The lateness histogram has 1 us bins up to this lateness, s (beyond it the
        percentiles read as the range; the max is exact).
    """

    def __init__(self, jitter_range: float) -> None:
        self.drops = dict.fromkeys(DROP_CAUSES, 0)
        self.counts = dict.fromkeys(PACKET_COUNTS, 0)
        self.faults = dict.fromkeys(("watchdog", "stroke", "non_finite", "overcurrent"), 0)
        self.ticks = 0
        self.rt_ticks = 0
        self.missed_deadlines = 0
        self.commands_missing = 0
        self.current_limited_ticks = 0
        self.resyncs = 0
        self.jit_bins = max(1, round(jitter_range * 1e6))
        self.jit_hist = np.zeros(self.jit_bins + 1, dtype=np.int64)
        self.jit_n = 0
        self.jit_sum = 0
        self.jit_max = 0
        self.jit_max_since = 0
        self.mark = self.rt_counters()

    def record_jitter(self, late_ns: int) -> None:
        """Count one realtime tick that started ``late_ns`` after its deadline."""
        self.jit_hist[min(late_ns // 1000, self.jit_bins)] += 1
        self.jit_n += 1
        self.jit_sum += late_ns
        self.jit_max = max(self.jit_max, late_ns)
        self.jit_max_since = max(self.jit_max_since, late_ns)

    def rt_counters(self) -> tuple:
        """A snapshot of the realtime counters (for :meth:`rt_stats` since then)."""
        return (self.jit_hist.copy(), self.jit_n, self.jit_sum, self.rt_ticks, self.missed_deadlines,
                self.commands_missing)

    def new_mark(self) -> None:
        """Start the ``since_reset`` statistics now."""
        self.mark = self.rt_counters()
        self.jit_max_since = 0

    def rt_stats(self, since_mark: bool) -> dict:
        """Realtime tick statistics, all or since :meth:`new_mark`."""
        if not since_mark:
            hist, n, tot, t0, m0, c0 = self.jit_hist, self.jit_n, self.jit_sum, 0, 0, 0
            jmax = self.jit_max
        else:
            h0, n0, s0, t0, m0, c0 = self.mark
            hist, n, tot = self.jit_hist - h0, self.jit_n - n0, self.jit_sum - s0
            jmax = self.jit_max_since
        jitter = None
        if n:
            cum = np.cumsum(hist)

            def pct(q: float) -> float:
                b = int(np.searchsorted(cum, max(1, math.ceil(q * n))))
                return min(b + 0.5, float(self.jit_bins))  # bin centre, us

            jitter = {"p50_us": min(pct(0.5), jmax * 1e-3), "p99_us": min(pct(0.99), jmax * 1e-3),
                      "max_us": jmax * 1e-3, "mean_us": tot / n * 1e-3, "n": int(n), "bin_us": 1.0}
        ticks = self.rt_ticks - t0
        missed = self.missed_deadlines - m0
        missing = self.commands_missing - c0
        return {"ticks": ticks, "jitter": jitter, "missed_deadlines": missed,
                "missed_deadline_fraction": missed / ticks if ticks else None,
                "commands_missing": missing,
                "command_missing_fraction": missing / ticks if ticks else None}

    def histogram(self) -> dict:
        """The lateness histogram of every realtime tick, sparse: ``{"bin_us": 1.0, "overflow_us":
        range, "counts": [[bin, n], ...]}`` (bin b holds lateness in [b, b + 1) us; the last
        bin, ``overflow_us``, everything later)."""
        nz = np.flatnonzero(self.jit_hist)
        return {"bin_us": 1.0, "overflow_us": float(self.jit_bins),
                "counts": [[int(b), int(self.jit_hist[b])] for b in nz]}
