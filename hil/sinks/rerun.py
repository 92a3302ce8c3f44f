"""Rerun sink of a campaign: live stream, saved ``.rrd`` or web viewer, with a default layout.

The sink implements :class:`~hil.sinks.base.CampaignSink` on plain arrays (never the physics
engine) and is opened from one spec string (``--rerun`` on the command line)::

    off | spawn | connect[=URL] | save=PATH.rrd | serve[=PORT]

Timelines
---------
``campaign_time`` (seconds, the timeline the default layout shows): the trials lie end to
end, trial ``j`` occupying ``[j T, (j + 1) T)`` with ``T`` the trial length (2 s), so
trial ``j``'s sample at ``t`` seconds into the trial is at ``j T + t``. The time-series
views of one trial show a window of ``T`` ending at the time cursor; the per-trial values
(RMS, parameters, the text log) sit at the end of their trial (``j T + T - tick``), so
clicking one of them (or following a live stream, or opening a file, where the cursor goes to
the end) shows exactly that trial's signals. ``trial`` (sequence): the per-trial values
only, for plotting them against the trial index. Recover the trial of a sample as
``floor(campaign_time / T)`` (``T`` is the recording property ``campaign.trial_length_s``).

Entity paths (``{a}`` an output axis ``y``/``rz``, ``{u}`` an input ``F_y``/``T_z``)
-------------------------------------------------------------------------------
* ``errors/{a}/e_t`` -- e(t) as measured (the I/O tick's rate, ``e_fine``), ``errors/{a}/e_t_true`` --
  e(t) from the noise-free positions (``e_fine_true``, when recorded), ``errors/{a}/e_k`` --
  e[k] (the control rate, points);
* ``signals/{a}/reference`` and ``signals/{a}/output`` (the tick's rate, measured output);
* ``inputs/{u}/u_ff`` and ``inputs/{u}/u_fb`` (the control rate);
* ``rms/{a}/{e_k,e_t,e_t_true}`` (RMS in the axis' display unit, :func:`display_unit`) and
  ``rms_log10/{a}/...`` (log10 of it: the viewer has no log axis); ``rms_trials/{a}`` -- a bar
  chart of log10 RMS e(t) true (e[k] where no true one) against the trial number, resent after
  every trial; ``theta_trials/<name>`` -- the same for each parameter the learning can move;
* ``theta/<name>`` (every parameter, in its unit) and ``theta_log10/<name>`` (log10 of
  ``|theta|``, parameters the learning can move only);
* ``log/trials`` -- one :class:`rerun.TextLog` per trial (RMS, abort, theta) and one at the end;
* ``beam/shape`` (line strip through the machine's bodies and sensors, in order along x),
  ``beam/reference`` (where the rigid beam should be: a machine whose first axes are a translation
  and a rotation), ``beam/sensors`` and ``beam/actuators`` (the machine's own sensors and
  actuators, from its MJCF sites and bodies), ``beam/bodies`` (the frames of its bodies), at every controller sample, displacements from the
  rest position magnified by ``displacement_scale`` (100, less for a machine with a long stroke).

Every view of an axis shows it in one unit (µm for m, µrad for rad, the SI unit otherwise); no
view draws a legend over its data (the colours are named in the views' titles).

Recording properties: ``scenario`` (the resolved scenario, flattened), ``campaign``
(run folder, trials, sampling, units) and, at the end, ``outcome``.

Whole-trial arrays go out with ``send_columns``, one call per entity and trial.
"""

from __future__ import annotations

import math
import os
import sys
import time
import urllib.parse
from pathlib import Path
from typing import Any, TextIO

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from hil.sinks.base import SINKS, CampaignInfo, TrialRecord

__all__ = ["RerunSink", "parse_rerun_mode", "blueprint", "web_viewer_url", "DISPLACEMENT_SCALE", "APP_ID",
           "TIMELINE", "DEFAULT_WEB_PORT", "DEFAULT_GRPC_PORT", "SERVE_LINGER_S", "COLORS", "ERROR_SCALE",
           "check_grpc_url", "has_display"]

APP_ID = "sdff_hil_campaign"
TIMELINE = "campaign_time"
DISPLACEMENT_SCALE = 100.0
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876
#: ``serve`` keeps serving after the campaign until the user stops it (Ctrl-C, SIGTERM): a
#: viewer on a slow machine may still be loading what was streamed.
SERVE_LINGER_S = math.inf
MODES = "off | spawn | connect[=URL] | save=PATH.rrd | serve[=PORT]"

#: Every view of an axis shows it in one display unit: micrometres / microradians for the SI units
#: m / rad (the errors after learning are ~1e-7 m, and the viewer's tick labels have too few digits to
#: show them in metres), the axis's own unit otherwise. Errors, reference and output, and the RMS per
#: trial all use it, so a quantity has one unit across the views.
ERROR_SCALE = {"m": (1e6, "µm"), "rad": (1e6, "µrad")}
#: Seconds ``connect`` waits for a viewer to accept a connection before it goes on without one.
CONNECT_PROBE_S = 2.0


def display_unit(unit: str) -> tuple[float, str]:
    """``(scale, unit shown)`` of an axis's SI ``unit`` in every view (:data:`ERROR_SCALE`)."""
    return ERROR_SCALE.get(unit, (1.0, unit))


def _listening(url: str, timeout_s: float) -> bool:
    """Whether something accepts a TCP connection at the gRPC address ``url`` within ``timeout_s``."""
    import socket

    u = urllib.parse.urlsplit(url)
    try:
        socket.create_connection((u.hostname or "127.0.0.1", u.port or DEFAULT_GRPC_PORT), timeout=timeout_s).close()
    except OSError:
        return False
    return True

# series colours, the same as the static figures' (sdff.paper.figstyle: true e(t) the main
# trace, measured lighter, e[k] red points); also what the browser test looks for on the page
COLORS = {
    "e_t": (160, 160, 160),       # e(t) measured: light grey
    "e_t_true": (31, 119, 180),   # e(t) true: blue, the main trace
    "e_k": (214, 39, 40),         # e[k]: red points
    "reference": (90, 90, 90),    # reference: grey
    "output": (44, 160, 44),      # output: green
    "u_ff": (148, 103, 189),      # feedforward: purple
    "u_fb": (23, 190, 207),       # feedback: cyan
    "beam": (60, 60, 60),
    "beam_reference": (170, 170, 170),
    "sensors": (44, 160, 44),
    "actuators": (31, 119, 180),
}


def check_grpc_url(url: str) -> str:
    """``url`` if it is a Rerun gRPC address ``rerun+http://HOST:PORT/proxy`` (or ``rerun+https``,
    ``rerun``), else a ValueError naming ``--rerun connect=URL`` (checked before anything runs:
    Rerun itself fails on a bad one only when the stream opens)."""
    u = urllib.parse.urlsplit(url)
    try:
        port = u.port
    except ValueError:
        port = None
    if u.scheme not in ("rerun", "rerun+http", "rerun+https") or not u.hostname or port is None or \
            u.path != "/proxy":
        raise ValueError("--rerun connect=URL needs a Rerun gRPC address rerun+http://HOST:PORT/proxy (e.g. "
                         f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy); got {url!r}")
    return url


def has_display() -> bool:
    """Whether a native viewer can open here (X11 or Wayland display, macOS, Windows)."""
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def parse_rerun_mode(spec: str | None) -> tuple[str, str | None]:
    """Split ``off | spawn | connect[=URL] | save=PATH | serve[=PORT]`` into (mode, argument)."""
    if spec is None or spec == "off":
        return "off", None
    mode, eq, arg = spec.partition("=")
    if mode == "spawn" and not eq:
        return "spawn", None
    if mode == "connect":
        if arg:
            check_grpc_url(arg)
        return "connect", arg or None
    if mode == "save":
        if not arg:
            raise ValueError("--rerun save=PATH needs a path; got 'save' without '=PATH'")
        return "save", arg
    if mode == "serve":
        if not eq:
            return "serve", None
        if not arg.isdigit() or not 1 <= int(arg) <= 65534:
            raise ValueError(f"--rerun serve=PORT needs a port in 1..65534 (the gRPC server takes PORT+1); "
                             f"got {spec!r}")
        return "serve", arg
    raise ValueError(f"--rerun must be {MODES}; got {spec!r}")


def web_viewer_url(web_port: int, grpc_url: str, host: str = "127.0.0.1") -> str:
    """The address that opens Rerun's web viewer on ``grpc_url``."""
    return f"http://{host}:{web_port}/?url={urllib.parse.quote(grpc_url, safe='')}"


#: The largest displacement drawn (m in the 3-D view) at the stroke; a machine whose stroke times
#: the scale exceeds it is drawn with a smaller magnification (at least 1).
MAX_DRAWN_STROKE = 0.25


def _displacement_scale(info: CampaignInfo, scale: float) -> float:
    """The y magnification of the 3-D view for the campaign's machine (its stroke from the description)."""
    name = (info.scenario or {}).get("machine")
    if not name:
        return scale
    from hil.model.machine import MachineError, load_machine

    try:
        stroke = load_machine(name).stroke
    except (MachineError, TypeError):
        return scale
    return scale if stroke * scale <= MAX_DRAWN_STROKE else max(1.0, MAX_DRAWN_STROKE / stroke)


def _bodies(groups: dict[str, list[int]]) -> list[int]:
    """The points of the line strip that are bodies (not sensors): the machine's own bodies."""
    sensors = set(groups.get("sensors", []))
    return [i for i in groups.get("beam", []) if i not in sensors]


def _fmt(x: Any) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.3g}"


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, key + "."))
        elif v is None:
            out[key] = "none"
        elif isinstance(v, (bool, int, float, str)):
            out[key] = v
        elif isinstance(v, (list, tuple)) and v and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                         for x in v):
            # one value per axis: one number per key (``reference.distance.0`` ..), so that a key keeps its
            # type across the recordings of one process (rerun fixes a component's type at its first use)
            out.update({f"{key}.{i}": float(x) for i, x in enumerate(v)})
        else:
            out[key] = str(v)
    return out


def _active(info: CampaignInfo) -> list[str]:
    return [n for n in info.parameter_names if n not in set(info.frozen)]


def _units(info: CampaignInfo) -> dict[str, str]:
    units = dict(zip(info.parameter_names, info.parameter_units))
    return {n: units.get(n, "") for n in info.parameter_names}


def blueprint(info: CampaignInfo, trial_length: float, *,
              displacement_scale: float = DISPLACEMENT_SCALE) -> rrb.Blueprint:
    """The default layout (see the module docstring and the README).

    Top: e(t) and e[k] per axis over one trial; middle: reference and output per axis and
    the inputs over the same trial; bottom: log10 RMS per trial per axis, log10 |theta| per
    trial (each parameter in its own tab too, in its unit), the beam and the trial log.
    """
    T, tick = float(trial_length), float(info.tick)
    # the window: one trial ending at the cursor; half a tick of margin so that the first
    # sample of the trial is in and the last one of the previous trial is out
    window = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-(T - 0.5 * tick)),
                                  end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    x_window = rrb.TimeAxis(view_range=rr.TimeRange(start=rrb.TimeRangeBoundary.cursor_relative(seconds=-(T - 0.5 * tick)),
                                                    end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0)))
    whole = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.infinite())
    units = dict(zip(info.axes, info.axis_units))
    in_units = dict(zip(info.inputs, info.input_units))

    def one_trial(origin: str, name: str) -> rrb.TimeSeriesView:
        # no legend (it would cover the data): the colours are named in the title
        return rrb.TimeSeriesView(origin=origin, name=name, time_ranges=[window], axis_x=x_window,
                                  plot_legend=rrb.PlotLegend(visible=False))

    def du(a: str) -> str:
        return display_unit(units[a])[1]

    errors = [one_trial(f"errors/{a}", f"e_{a} [{du(a)}]: e(t) true (blue), measured (grey), e[k] (red)")
              for a in info.axes]
    signals = [one_trial(f"signals/{a}", f"{a} [{du(a)}]: reference (grey), output (green)") for a in info.axes]
    inputs = [one_trial(f"inputs/{u}", f"{u} [{in_units[u]}]: u_ff (purple), u_fb (cyan)") for u in info.inputs]
    # per trial: bars against the trial number (bar j = trial j), and the same values on campaign_time
    rms_bars = [rrb.BarChartView(origin=f"rms_trials/{a}", name=f"log10 RMS e_{a}(t) true [{du(a)}] per trial (x: trial)",
                                 plot_legend=rrb.PlotLegend(visible=False)) for a in info.axes]
    rms = [rrb.TimeSeriesView(origin=f"rms_log10/{a}",
                              name=f"log10 RMS e_{a} [{du(a)}]: e(t) true (blue), measured (grey), e[k] (red); "
                                   "trial j at (j+1) T", time_ranges=[whole], plot_legend=rrb.PlotLegend(visible=False))
           for a in info.axes]
    active = _active(info)
    pu = _units(info)
    theta_views = [rrb.BarChartView(origin=f"theta_trials/{n}", name=f"theta_{n} [{pu[n]}] per trial (x: trial)",
                                    plot_legend=rrb.PlotLegend(visible=False)) for n in active]
    theta_views += [rrb.TimeSeriesView(
        origin="theta_log10", contents=[f"theta_log10/{n}" for n in active] or "$origin/**",
        name="log10 |theta| per trial (trial j at (j+1) T)",
        time_ranges=[whole], plot_legend=rrb.PlotLegend(visible=False))]
    by_unit: dict[str, list[str]] = {}
    for n in active:
        by_unit.setdefault(pu[n] or "-", []).append(n)
    theta_views += [rrb.TimeSeriesView(origin="theta", contents=[f"theta/{n}" for n in names],
                                       name=f"theta [{u}]: {', '.join(names)}", time_ranges=[whole],
                                       plot_legend=rrb.PlotLegend(visible=False))
                    for u, names in by_unit.items()]
    machine = (info.scenario or {}).get("machine") or "flexible_beam"
    name = Path(str(machine)).name
    eye = (rrb.EyeControls3D(kind="Orbital", position=(0.0, 0.05, 0.36), look_target=(0.0, 0.05, 0.0),
                             eye_up=(0.0, 1.0, 0.0)) if name == "flexible_beam" else None)
    beam = rrb.Spatial3DView(
        origin="beam", name=f"{name}: bodies, sensors, actuators (displacements x{displacement_scale:.3g})",
        **({"eye_controls": eye} if eye is not None else {}), line_grid=rrb.LineGrid3D(visible=False))
    log = rrb.TextLogView(origin="log", name="trial log")
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(*errors),
            rrb.Horizontal(*signals, *inputs),
            rrb.Horizontal(*(rrb.Tabs(b, r, active_tab=0) for b, r in zip(rms_bars, rms)),
                           rrb.Tabs(*theta_views, active_tab=0), rrb.Tabs(beam, log, active_tab=0),
                           column_shares=[1] * len(rms) + [1.3, 1.2]),
            row_shares=[3.4, 2, 2.6],
        ),
        rrb.TimePanel(state="expanded", timeline=TIMELINE, play_state="following"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )


@SINKS.add("rerun", "Stream every trial to the Rerun viewer (spawn, connect, serve or save an .rrd).")
class RerunSink:
    """Streams a campaign to Rerun; implements :class:`~hil.sinks.base.CampaignSink`.

    Parameters
    ----------
    spec : str
        ``off`` (does nothing), ``spawn`` (a native viewer), ``connect[=URL]`` (a running
        viewer, default ``rerun+http://127.0.0.1:9876/proxy``), ``save=PATH.rrd`` or
        ``serve[=PORT]`` (Rerun's web viewer on ``PORT``, default 9090, fed by a gRPC
        server on ``PORT + 1``, default 9876; the address to open is printed on stderr).
    recording_id : str, optional
        The recording id (the campaign uses the run folder's name).
    serve_linger_s : float
        ``serve`` only: how long :meth:`close` keeps serving after the last trial so that a
        viewer opened late still gets the data (Ctrl-C ends it early). A viewer that is
        open keeps the data after the server stops.
    displacement_scale : float
        Magnification of the displacements from the rest position in the 3D view.
    log : file
        Where the sink prints addresses and notices (stderr).

    Attributes
    ----------
    url : str or None
        ``serve``: the web viewer address to open; ``connect``: the gRPC address.
    """

    def __init__(self, spec: str | None = "off", *, recording_id: str | None = None,
                 serve_linger_s: float = SERVE_LINGER_S, displacement_scale: float = DISPLACEMENT_SCALE,
                 log: TextIO | None = None) -> None:
        self.mode, self.arg = parse_rerun_mode(spec)
        self.recording_id = recording_id
        self.serve_linger_s = float(serve_linger_s)
        self.scale = float(displacement_scale)
        self._log = log
        self.url: str | None = None
        self.grpc_url: str | None = None
        self.info: CampaignInfo | None = None
        self.T: float | None = None
        self._blueprint_sent = False
        self._bars: dict[str, dict[int, float]] = {}  # axis -> trial -> log10 RMS (the bar charts per trial)
        self._theta_bars: dict[str, dict[int, float]] = {}  # parameter -> trial -> theta
        self._rest: np.ndarray | None = None  # the machine's points at rest (the 3-D view's reference)
        self._last_time: float = 0.0
        self._pending_styles: dict[str, list] = {}
        self.rec: rr.RecordingStream | None = None
        if self.mode != "off":
            self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
            self.rec.set_log_time_enabled(False)

    @property
    def enabled(self) -> bool:
        return self.rec is not None

    def _say(self, msg: str) -> None:
        print(f"[rerun] {msg}", file=self._log or sys.stderr, flush=True)

    # -- protocol ---------------------------------------------------------------------------
    def start(self, info: CampaignInfo) -> None:
        """Open the stream (file, viewer or servers), send the layout, properties and styles."""
        if self.rec is None:
            return
        self.info = info
        self.scale = _displacement_scale(info, self.scale)
        duration = (info.scenario.get("reference") or {}).get("duration") if info.scenario else None
        self.T = float(duration) if duration else None
        bp = blueprint(info, self.T, displacement_scale=self.scale) if self.T else None
        self._blueprint_sent = bp is not None
        rec = self.rec
        if self.mode == "save":
            Path(self.arg).parent.mkdir(parents=True, exist_ok=True)
            rec.save(self.arg, default_blueprint=bp)
        elif self.mode == "spawn":
            rec.spawn(default_blueprint=bp)
        elif self.mode == "connect":
            self.url = self.arg or f"rerun+http://127.0.0.1:{DEFAULT_GRPC_PORT}/proxy"
            if not _listening(self.url, CONNECT_PROBE_S):
                self._say(f"no viewer listens at {self.url} (nothing accepted a connection within "
                          f"{CONNECT_PROBE_S:g} s): continuing without a viewer; the run folder holds every trial "
                          "(start one with: rerun, then --rerun connect; or use --rerun save=PATH.rrd)")
                self.rec = None
                self.info = None
                return
            rec.connect_grpc(self.url, default_blueprint=bp)
        else:  # serve
            web = int(self.arg) if self.arg else DEFAULT_WEB_PORT
            grpc = web + 1 if self.arg else DEFAULT_GRPC_PORT
            self.grpc_url = rec.serve_grpc(grpc_port=grpc, default_blueprint=bp)
            rr.serve_web_viewer(web_port=web, open_browser=False, connect_to=self.grpc_url)
            self.url = web_viewer_url(web, self.grpc_url)
            self._say(f"serving the web viewer: open {self.url}")
            self._say(f"  (native viewer: rerun {self.grpc_url}; from another machine forward both ports, "
                      f"e.g. ssh -L {web}:127.0.0.1:{web} -L {grpc}:127.0.0.1:{grpc} HOST)")
        name = Path(info.run_dir).name or "campaign"
        sc = info.scenario or {}
        rec.send_recording_name(f"{name}: {sc.get('structure', '?')} / {sc.get('differentiator', '?')}, "
                                f"{info.trials} trials")
        if sc:
            rec.send_property("scenario", rr.AnyValues(**_flatten(sc)))
        camp = {"run_dir": str(info.run_dir), "trials": int(info.trials), "first_trial": int(info.first_trial),
                "Ts_s": float(info.Ts), "tick_s": float(info.tick), "trial_length_s": self.T or float("nan"),
                "axes": ", ".join(f"{a} [{u}]" for a, u in zip(info.axes, info.axis_units)),
                "inputs": ", ".join(f"{a} [{u}]" for a, u in zip(info.inputs, info.input_units)),
                "parameters": ", ".join(f"{n} [{u}]" for n, u in _units(info).items()),
                "frozen": ", ".join(info.frozen) or "none",
                "timeline": f"{TIMELINE}: trial j occupies [j T, (j+1) T)"}
        rec.send_property("campaign", rr.AnyValues(**camp))
        self._styles()

    def trial(self, record: TrialRecord) -> None:
        """Send one trial: signals over its window of ``campaign_time``, then its summary."""
        if self.rec is None:
            return
        if self.info is None:
            raise RuntimeError("RerunSink.trial() before start()")
        info, a, j = self.info, record.arrays, int(record.index)
        t, tf = np.asarray(a["t"], float), np.asarray(a["t_fine"], float)
        if self.T is None:  # the scenario did not say: the trial's own length
            self.T = float(len(t) * info.Ts)
        if not self._blueprint_sent:
            self.rec.send_blueprint(blueprint(info, self.T, displacement_scale=self.scale),
                                    make_active=True, make_default=True)
            self._blueprint_sent = True
        off = j * self.T
        tk, tF = t + off, tf + off
        units = dict(zip(info.axes, info.axis_units))
        for i, ax in enumerate(info.axes):
            k = display_unit(units[ax])[0]
            self._series(f"errors/{ax}/e_t", tF, k * np.asarray(a["e_fine"][:, i], float))
            if "e_fine_true" in a:
                self._series(f"errors/{ax}/e_t_true", tF, k * np.asarray(a["e_fine_true"][:, i], float))
            self._series(f"errors/{ax}/e_k", tk, k * np.asarray(a["e"][:, i], float))
            # the reference is a smooth polynomial: its controller samples draw the same line
            # as its samples at the tick, for a fraction of the recording
            self._series(f"signals/{ax}/reference", tk, k * np.asarray(a["r"][:, i], float))
            self._series(f"signals/{ax}/output", tF, k * np.asarray(a["y_fine"][:, i], float))
        for i, u in enumerate(info.inputs):
            self._series(f"inputs/{u}/u_ff", tk, a["u_ff"][:, i])
            self._series(f"inputs/{u}/u_fb", tk, a["u_fb"][:, i])
        if "beam_points" in a and info.beam_groups:
            self._beam(tk, np.asarray(a["beam_points"], float), np.asarray(a["r"], float))
        t_end = off + (float(tf[-1]) if tf.size else self.T - info.tick)
        self._last_time = max(self._last_time, t_end)
        self._summary(j, t_end, record)

    def close(self, status: str = "completed", reason: str | None = None, *, timeout_s: float = 10.0) -> str | None:
        """Log the outcome, flush and close; returns a warning if the stream could not be flushed.

        A viewer that is not there (``connect`` with nothing listening) must not hang the
        campaign: the flush waits at most ``timeout_s`` seconds. ``serve`` keeps serving
        ``serve_linger_s`` seconds more (Ctrl-C ends it early). The run folder holds all
        data either way.
        """
        if self.rec is None:
            return None
        rec = self.rec
        msg = None
        try:
            if self.info is not None:
                text = f"campaign {status}" + (f": {reason}" if reason else "")
                level = "INFO" if status == "completed" else "WARN"
                self._send("log/trials", [self._last_time], None,
                           rr.TextLog.columns(text=[text], level=[level]))
                rec.send_property("outcome", rr.AnyValues(status=status, reason=reason or "none"))
            rec.flush(timeout_sec=timeout_s)
        except Exception as exc:  # rerun raises on timeout
            msg = f"Rerun stream ({self.mode}) could not be flushed within {timeout_s:g} s: {exc}"
        if self.mode == "serve" and self.info is not None and self.serve_linger_s > 0:
            until = ("until you stop it (Ctrl-C)" if math.isinf(self.serve_linger_s)
                     else f"for {self.serve_linger_s:g} s (Ctrl-C to stop now)")
            self._say(f"campaign {status}; still serving {self.url} {until}: a viewer that is still loading, or "
                      "opens now, gets the whole campaign (an open viewer keeps the data after the server stops)")
            try:
                end = time.monotonic() + self.serve_linger_s
                while time.monotonic() < end:
                    time.sleep(min(0.5, max(0.0, end - time.monotonic())))
            except KeyboardInterrupt:
                self._say("stopped serving")
        if self.mode != "connect" or msg is None:
            rec.disconnect()
        self.rec = None
        return msg

    # -- helpers ----------------------------------------------------------------------------
    def _send(self, path: str, times: Any, trial: int | None, columns: Any) -> None:
        self._ensure_style(path)
        idx = [rr.TimeColumn(TIMELINE, duration=np.asarray(times, float))]
        if trial is not None:
            idx.append(rr.TimeColumn("trial", sequence=np.full(len(times), trial, dtype=np.int64)))
        self.rec.send_columns(path, indexes=idx, columns=columns)

    def _series(self, path: str, t: np.ndarray, values: np.ndarray) -> None:
        values = np.asarray(values, float)
        ok = np.isfinite(values)  # rows after an abort are NaN
        if ok.any():
            self._send(path, t[ok], None, rr.Scalars.columns(scalars=values[ok]))

    def _scalar(self, path: str, t: float, trial: int, value: Any) -> None:
        if value is not None and np.isfinite(value):
            self._send(path, [t], trial, rr.Scalars.columns(scalars=[float(value)]))

    def _styles(self) -> None:
        """Collect every entity's static style; each is sent with the entity's first data."""
        info = self.info
        styles: dict[str, list] = {}

        class _Collect:
            @staticmethod
            def log(path: str, arch: Any, static: bool = True) -> None:
                styles.setdefault(path, []).append(arch)

        rec = _Collect
        c = COLORS
        units = dict(zip(info.axes, info.axis_units))
        f_tick, f_ctrl = f"{1.0 / float(info.tick):.6g} Hz", f"{1.0 / float(info.Ts):.6g} Hz"  # the machine's rates
        for ax in info.axes:
            eu = display_unit(units[ax])[1]
            u = eu  # one unit per quantity across the views
            rec.log(f"errors/{ax}/e_t", rr.SeriesLines(colors=c["e_t"], names=f"e_{ax}(t) measured, {f_tick} [{eu}]",
                                                       widths=1.0), static=True)
            rec.log(f"errors/{ax}/e_t_true", rr.SeriesLines(colors=c["e_t_true"], widths=2.0,
                                                            names=f"e_{ax}(t) true (noise-free) [{eu}]"), static=True)
            rec.log(f"errors/{ax}/e_k", rr.SeriesPoints(colors=c["e_k"], names=f"e_{ax}[k], {f_ctrl} [{eu}]",
                                                        markers="circle", marker_sizes=2.0), static=True)
            rec.log(f"signals/{ax}/reference", rr.SeriesLines(colors=c["reference"], names=f"r_{ax} [{u}]",
                                                              widths=2.0), static=True)
            rec.log(f"signals/{ax}/output", rr.SeriesLines(colors=c["output"], names=f"{ax}(t) measured [{u}]",
                                                           widths=1.5), static=True)
            for key, label, col in (("e_k", f"e_{ax}[k]", c["e_k"]), ("e_t", f"e_{ax}(t) measured", c["e_t"]),
                                    ("e_t_true", f"e_{ax}(t) true", c["e_t_true"])):
                rec.log(f"rms/{ax}/{key}", rr.SeriesLines(colors=col, names=f"RMS {label} [{u}]"), static=True)
                rec.log(f"rms_log10/{ax}/{key}", rr.SeriesLines(colors=col, names=f"log10 RMS {label} ({u})"),
                        static=True)
                rec.log(f"rms_log10/{ax}/{key}", rr.SeriesPoints(colors=col, markers="circle", marker_sizes=3.0,
                                                                 names=f"log10 RMS {label} ({u})"), static=True)
        in_units = dict(zip(info.inputs, info.input_units))
        for u in info.inputs:
            rec.log(f"inputs/{u}/u_ff", rr.SeriesLines(colors=c["u_ff"], names=f"{u} u_ff [{in_units[u]}]",
                                                       widths=1.5), static=True)
            rec.log(f"inputs/{u}/u_fb", rr.SeriesLines(colors=c["u_fb"], names=f"{u} u_fb [{in_units[u]}]",
                                                       widths=1.5), static=True)
        for n, unit in _units(info).items():
            rec.log(f"theta/{n}", rr.SeriesLines(names=f"{n} [{unit}]"), static=True)
            rec.log(f"theta_log10/{n}", rr.SeriesLines(names=f"log10|{n}| ({unit})"), static=True)
            rec.log(f"theta_log10/{n}", rr.SeriesPoints(names=f"log10|{n}| ({unit})", markers="circle",
                                                        marker_sizes=2.5), static=True)
        # the machine: world coordinates, z up; displacements from the rest position magnified
        rec.log("beam", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        g = info.beam_groups
        names = list(info.beam_point_names)
        rec.log("beam/shape", rr.LineStrips3D.from_fields(colors=c["beam"], radii=0.004,
                                                          labels=["beam"], show_labels=False), static=True)
        rec.log("beam/reference", rr.LineStrips3D.from_fields(colors=c["beam_reference"], radii=0.0015,
                                                              labels=["reference (rigid)"], show_labels=False),
                static=True)
        for grp, radius in (("sensors", 0.007), ("actuators", 0.011)):
            labels = [names[i] for i in g.get(grp, [])] if names else None
            rec.log(f"beam/{grp}", rr.Points3D.from_fields(colors=c[grp], radii=radius, labels=labels,
                                                           show_labels=True), static=True)
        bodies = _bodies(g)
        if bodies:  # the machine's bodies (carriages, segments, ...): their frames, named on hover
            rec.log("beam/bodies", rr.Points3D.from_fields(colors=c["beam"], radii=0.004,
                                                           labels=[names[i] for i in bodies] if names else None,
                                                           show_labels=False), static=True)
        self._pending_styles = styles
        self._ensure_style("beam")

    def _ensure_style(self, path: str) -> None:
        for arch in self._pending_styles.pop(path, ()):
            self.rec.log(path, arch, static=True)

    def _beam(self, tk: np.ndarray, P: np.ndarray, r: np.ndarray) -> None:
        g = self.info.beam_groups
        ok = np.all(np.isfinite(P.reshape(P.shape[0], -1)), axis=1)
        if not ok.any():
            return
        P, tt = P[ok].copy(), tk[ok]
        if self._rest is None:
            self._rest = P[0].copy()  # the first sample of the first trial: the machine at rest
        P = self._rest + self.scale * (P - self._rest)  # displacements magnified about the rest position
        n = tt.size
        line = P[:, g.get("beam", []), :]
        if line.shape[1] >= 2:
            self._send("beam/shape", tt, None,
                       rr.LineStrips3D.columns(strips=list(line)).partition(np.ones(n, dtype=np.int64)))
            # the rigid beam at the reference: y = r_y + x tan(r_rz) at each point's x (a machine
            # whose first two axes are a y translation [m] and a rotation about z [rad], as the beam's)
            rr_ok = r[ok]
            x = line[:, :, 0]
            y0 = self._rest[g.get("beam", []), 1]
            ref = (np.stack([x, y0 + (rr_ok[:, [0]] + x * np.tan(rr_ok[:, [1]])) * self.scale, line[:, :, 2]], axis=-1)
                   if r.shape[1] >= 2 and tuple(self.info.axis_units[:2]) == ("m", "rad") else None)
            if ref is not None and np.all(np.isfinite(ref)):
                self._send("beam/reference", tt, None,
                           rr.LineStrips3D.columns(strips=list(ref)).partition(np.ones(n, dtype=np.int64)))
        for grp in ("sensors", "actuators", "bodies"):
            idx = g.get(grp, []) if grp != "bodies" else _bodies(g)
            if idx:
                pts = P[:, idx, :].reshape(-1, 3)
                self._send(f"beam/{grp}", tt, None,
                           rr.Points3D.columns(positions=pts).partition(np.full(n, len(idx), dtype=np.int64)))

    def _summary(self, j: int, t_end: float, record: TrialRecord) -> None:
        info, s, a = self.info, record.summary, record.arrays
        units = dict(zip(info.axes, info.axis_units))
        for ax in info.axes:
            k = display_unit(units[ax])[0]
            for key, skey in (("e_k", "rms_ek"), ("e_t", "rms_et"), ("e_t_true", "rms_et_true")):
                v = (s.get(skey) or {}).get(ax)
                if v is None:
                    continue
                self._scalar(f"rms/{ax}/{key}", t_end, j, k * v)
                if v > 0:
                    self._scalar(f"rms_log10/{ax}/{key}", t_end, j, math.log10(k * v))
            d = s.get("rms_et_true") or {}
            v = d.get(ax) if d.get(ax) is not None else (s.get("rms_ek") or {}).get(ax)
            self._bars.setdefault(ax, {})[j] = math.log10(k * v) if v else 0.0
            tr = sorted(self._bars[ax])
            self._send(f"rms_trials/{ax}", [t_end], j,
                       rr.BarChart.columns(values=[np.array([self._bars[ax][i] for i in tr])],
                                           abscissa=[np.array(tr, dtype=float)]))
        theta = dict(s.get("theta") or {})
        if not theta and "theta" in a:
            theta = dict(zip(info.parameter_names, np.asarray(a["theta"], float).tolist()))
        frozen = set(info.frozen)
        for n in (n for n in info.parameter_names if n not in frozen and n in theta):
            v = theta[n]
            self._theta_bars.setdefault(n, {})[j] = float(v) if v is not None and np.isfinite(v) else 0.0
            tr = sorted(self._theta_bars[n])
            self._send(f"theta_trials/{n}", [t_end], j,
                       rr.BarChart.columns(values=[np.array([self._theta_bars[n][i] for i in tr])],
                                           abscissa=[np.array(tr, dtype=float)]))
        for n, v in theta.items():
            self._scalar(f"theta/{n}", t_end, j, v)
            if n not in frozen and v is not None and v != 0 and np.isfinite(v):
                self._scalar(f"theta_log10/{n}", t_end, j, math.log10(abs(v)))
        aborted = bool(s.get("aborted", False))
        pu = _units(info)

        def rms(key: str) -> str:  # in the display unit of every other view
            d = s.get(key) or {}

            def one(ax: str) -> str:
                k, u = display_unit(units[ax])
                v = d.get(ax)
                return f"{ax} {_fmt(None if v is None else k * v)} {u}"
            return ", ".join(one(ax) for ax in info.axes)

        parts = [f"trial {j}" + (" (replayed on resume)" if record.replayed else ""),
                 f"RMS e[k]: {rms('rms_ek')}", f"RMS e(t): {rms('rms_et')}"]
        if s.get("rms_et_true"):
            parts.append(f"RMS e(t) true: {rms('rms_et_true')}")
        parts.append("aborted: " + (str(s.get("abort_reason") or "yes") if aborted else "no"))
        parts.append("theta: " + ", ".join(f"{n}={_fmt(v)} {pu.get(n, '')}".rstrip()
                                          for n, v in theta.items() if n not in frozen))
        self._send("log/trials", [t_end], j, rr.TextLog.columns(text=[" | ".join(parts)],
                                                                level=["WARN" if aborted else "INFO"]))
