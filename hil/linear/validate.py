"""Validating the emulator against a linear model: the pieces every machine's validation shares.

A random-phase multisine (:func:`multisine`), the coherence of its steady-state periods
(:func:`period_coherence`), a measured FRF (:class:`MultisineFRF`) saved as ``validate_frf.npz``
(:func:`save_frf`: frequencies and the complex responses with the machine's input and axis names,
no pickles) and read back as a python-control ``FrequencyResponseData`` (:func:`load_frf`).

``hil validate --machine NAME`` runs a machine's own ``validation`` hook of its ``machine.toml``
if it names one (the flexible beam's Fig. 9 comparison,
:mod:`hil.models.flexible_beam.beam_validate`), else
:func:`hil.linear.validate_machine.validate_machine` (modes and a multisine FRF against the
machine's linear model).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import control
import numpy as np

from sdff._validation import check_int, check_positive

__all__ = ["multisine", "MultisineFRF", "period_coherence", "save_frf", "load_frf", "FRF_FILE", "FRF_EFFECTS"]

#: Effects of the ``experiment`` profile that belong in the FRF (linear dynamics and gains).
FRF_EFFECTS: tuple[str, ...] = ("delay", "amplifier", "dac", "mismatch", "coupling")

#: File name of the saved FRF in ``out_dir``.
FRF_FILE = "validate_frf.npz"


def multisine(n_period: int, bins: np.ndarray, rms: float, *, seed: int = 0) -> np.ndarray:
    """Random-phase multisine over one period of ``n_period`` samples with unit-amplitude
    components at the DFT ``bins``, scaled to the requested RMS."""
    n_period = check_int("n_period", n_period, minimum=4)
    rms = check_positive("rms", rms)
    rng = np.random.default_rng(seed)
    spec = np.zeros(n_period // 2 + 1, dtype=complex)
    spec[bins] = np.exp(2j * np.pi * rng.random(len(bins)))
    x = np.fft.irfft(spec, n_period)
    return x * (rms / np.sqrt(np.mean(x**2)))


@dataclass
class MultisineFRF:
    """A measured 2x2 FRF at the excited frequencies."""

    f_hz: np.ndarray
    G: np.ndarray  # (n_f, 2, 2) complex
    peak_displacement: float
    periods: int
    #: Magnitude-squared coherence between input j and output i over the steady-state periods,
    #: (n_f, 2, 2) in [0, 1]; None when not measured (identically 1 with a single steady-state period).
    coherence: np.ndarray | None = None


def period_coherence(y: np.ndarray, u: np.ndarray, bins: np.ndarray) -> np.ndarray:
    """Magnitude-squared coherence of ``u`` and ``y`` at ``bins``, averaged over whole periods.

    With ``Y_p``, ``U_p`` the DFTs of period ``p`` (rectangular window, exact for a periodic
    excitation), ``gamma^2 = |sum_p Y_p conj(U_p)|^2 / (sum_p |Y_p|^2 sum_p |U_p|^2)``
    (Cauchy-Schwarz: in [0, 1]; 1 when every period is the same up to a common gain, lower
    when noise or nonlinearity changes the periods).

    Parameters
    ----------
    y, u : ndarray, shape (n_periods, P)
        One row per steady-state period.
    bins : ndarray of int
        DFT bins (excited lines).
    """
    Y = np.fft.rfft(np.asarray(y, dtype=float), axis=1)[:, bins]
    U = np.fft.rfft(np.asarray(u, dtype=float), axis=1)[:, bins]
    num = np.abs((Y * np.conj(U)).sum(axis=0)) ** 2
    den = (np.abs(Y) ** 2).sum(axis=0) * (np.abs(U) ** 2).sum(axis=0)
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0).clip(0.0, 1.0)


def save_frf(path: str | Path, frf: MultisineFRF, Ts: float, *, inputs: Sequence[str], outputs: Sequence[str],
             input_units: Sequence[str], output_units: Sequence[str]) -> Path:
    """Save a measured FRF as an ``.npz`` (numpy arrays only: no pickle) with the machine's input and
    axis names and units.

    Keys: ``f_hz`` (n_f,), ``G`` (n_f, n_outputs, n_inputs) complex128 with ``G[k, i, j]`` from input j to
    output i, ``inputs`` / ``outputs`` (names), ``input_units`` / ``output_units``, ``Ts``
    (s; the responses are ZOH-equivalent at Ts), ``peak_displacement`` (m) and
    ``periods``. Written atomically.

    Parameters
    ----------
    path : str or Path
        Target file.
    frf : MultisineFRF
        The measurement.
    Ts : float
        Sampling time of the data, s.
    inputs, outputs, input_units, output_units : sequence of str
        The machine's decoupled inputs and axes (``Machine.input_names`` ...), one per column / row of ``G``.

    Returns
    -------
    Path
    """
    G = np.asarray(frf.G)
    if G.ndim != 3 or G.shape[1:] != (len(outputs), len(inputs)) or len(input_units) != len(inputs) \
            or len(output_units) != len(outputs):
        raise ValueError(f"frf.G must have shape (n_f, {len(outputs)}, {len(inputs)}) for outputs {list(outputs)} and "
                         f"inputs {list(inputs)}, one unit each; got G of shape {G.shape}, "
                         f"{len(output_units)} output and {len(input_units)} input units")
    import io

    from hil.campaign.runfolder import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, f_hz=np.asarray(frf.f_hz, dtype=float), G=np.asarray(frf.G, dtype=complex),
             inputs=np.array(inputs), outputs=np.array(outputs), input_units=np.array(input_units),
             output_units=np.array(output_units), Ts=np.float64(Ts),
             peak_displacement=np.float64(frf.peak_displacement), periods=np.int64(frf.periods))
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def load_frf(path: str | Path) -> control.FrequencyResponseData:
    """Read a FRF saved by :func:`save_frf` as a python-control ``FrequencyResponseData``.

    Parameters
    ----------
    path : str or Path
        A ``validate_frf.npz``.

    Returns
    -------
    control.FrequencyResponseData
        The machine's axes (outputs) x its decoupled inputs, named as saved, at ``omega = 2 pi f_hz``
        rad/s, with ``dt = Ts``; the data are ``sys.frdata`` (n_out, n_in, n_f) or ``sys.eval(w)``,
        and ``control.bode_plot(sys)`` draws them. (python-control 0.10's
        ``frequency_response`` of a discrete-time FRD raises; use ``eval``.)

    Raises
    ------
    ValueError
        The file lacks a key or its arrays have the wrong shape (names the file).
    """
    p = Path(path)
    with np.load(p, allow_pickle=False) as z:
        missing = [k for k in ("f_hz", "G", "inputs", "outputs", "Ts") if k not in z.files]
        if missing:
            raise ValueError(f"{p} must hold f_hz, G, inputs, outputs and Ts (a validate_frf.npz); it lacks "
                             f"{', '.join(missing)}")
        f_hz, G = np.asarray(z["f_hz"], dtype=float), np.asarray(z["G"])
        inputs, outputs, Ts = [str(x) for x in z["inputs"]], [str(x) for x in z["outputs"]], float(z["Ts"])
    if G.ndim != 3 or G.shape[0] != f_hz.size or G.shape[1:] != (len(outputs), len(inputs)):
        raise ValueError(f"{p}: G must have shape (n_f, n_outputs, n_inputs) = ({f_hz.size}, {len(outputs)}, "
                         f"{len(inputs)}); got {G.shape}")
    return control.frd(np.moveaxis(G, 0, -1), 2 * np.pi * f_hz, dt=Ts, inputs=inputs, outputs=outputs,
                       name="emulator FRF (multisine)")
