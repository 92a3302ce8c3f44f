r"""MIMO fixed-structure sampled-data feedforward, eqs. (38) and (53)-(58).

.. math:: F(\theta) = \Theta_p + \Theta_v\xi + \Theta_a\xi^2 + \Theta_s\xi^4 \qquad (38)

for a square system (n_u = n_y = n) and any subset of derivative orders. Entry
:math:`(\Theta_m)_{ij}` maps the m-th sampled-data derivative of the reference of
*output j* to *input i*; its physical name follows the paper's (53)-(56):
``"a21"`` is :math:`\theta_{a21}`, the acceleration term from the reference of output 1
(``y``) to input 2 (``T_z``). Order letters: ``p`` (0, position/stiffness), ``v`` (1,
velocity/damping), ``a`` (2, acceleration/mass), ``j`` (3, jerk), ``s`` (4,
snap/compliance); higher orders are named ``d5``, ``d6``, ... With more than 9 axes the
indices are separated: ``"a10_2"``.

Parameter ordering follows (58): for every input ``i`` (row of :math:`\Theta`), for
every output ``j`` whose term is in the structure, for every order:
:math:`\theta = [\theta_{11}, \theta_{12}, \theta_{21}, \theta_{22}]^T`,
:math:`\theta_{ij} = [\theta_{pij}, \theta_{vij}, \theta_{aij}, \theta_{sij}]`. The
diagonal structure (57) keeps only ``i == j``; the full structure (58) keeps all pairs.

Basis layout (used consistently by :mod:`sdff.ilc`)
---------------------------------------------------
The MIMO basis is an array ``Psi`` of shape ``(N, n_u, n_theta)`` with
``u_ff[k] = Psi[k] @ theta``: ``Psi[k, i, p]`` is the basis function of parameter ``p``
on input ``i`` at sample ``k`` (zero unless parameter ``p`` acts on input ``i``). Its
lifted (stacked) form, the matrix :math:`\Psi` of (43)-(52), is
``Psi.reshape(N * n_u, n_theta)``: *sample-major*, row ``k * n_u + i``, matching lifted
signals ``u.reshape(-1)`` of ``(N, n_u)`` arrays (see :func:`stack_basis`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from fractions import Fraction
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from sdff._validation import check_finite_array, check_int
from sdff.registry import STRUCTURES

__all__ = [
    "Parameter",
    "FeedforwardStructure",
    "stack_basis",
    "unstack_basis",
    "diagonal_pairs",
    "full_pairs",
    "derived_unit",
    "ORDER_LETTERS",
]

ORDER_LETTERS = {0: "p", 1: "v", 2: "a", 3: "j", 4: "s"}
_ORDER_WORDS = {0: "position", 1: "velocity", 2: "acceleration", 3: "jerk", 4: "snap"}


# ---------------------------------------------------------------------------
# Minimal unit algebra for parameter units
# ---------------------------------------------------------------------------

_DERIVED: dict[str, dict[str, Fraction]] = {
    "N": {"kg": Fraction(1), "m": Fraction(1), "s": Fraction(-2)},
    "J": {"kg": Fraction(1), "m": Fraction(2), "s": Fraction(-2)},
    "W": {"kg": Fraction(1), "m": Fraction(2), "s": Fraction(-3)},
    "Nm": {"kg": Fraction(1), "m": Fraction(2), "s": Fraction(-2)},
    "Hz": {"s": Fraction(-1)},
    "rad": {},  # dimensionless (SI); dropped from the parameter units
    "1": {},
}
_TOKEN = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*)(?:\^\(?(-?\d+(?:/\d+)?)\)?)?$")


def _parse_unit(name: str, text: str) -> dict[str, Fraction]:
    """Parse e.g. ``"N m"``, ``"kg m^2/s"``, ``"rad"`` into base-unit exponents."""
    if not isinstance(text, str):
        raise TypeError(f"{name} must be a unit string such as 'N' or 'N m'; got {text!r}")
    out: dict[str, Fraction] = {}
    parts = text.replace("*", " ").replace("·", " ").split("/")
    for pos, part in enumerate(parts):
        sign = 1 if pos == 0 else -1
        for tok in part.split():
            if tok == "1":
                continue
            mt = _TOKEN.match(tok)
            if mt is None:
                raise ValueError(
                    f"{name} must be a unit like 'N', 'N m', 'kg m^2/s'; got {text!r} "
                    f"(cannot read {tok!r})"
                )
            sym, exp = mt.group(1), Fraction(mt.group(2) or 1)
            for base, e in _DERIVED.get(sym, {sym: Fraction(1)}).items():
                out[base] = out.get(base, Fraction(0)) + sign * exp * e
    return {k: v for k, v in out.items() if v != 0}


def _fmt_pow(sym: str, e: Fraction) -> str:
    return sym if e == 1 else f"{sym}^{e}"


def _format_unit(exps: Mapping[str, Fraction]) -> str:
    """Format base-unit exponents, using N where a force appears (kg s^-k, k >= 1)."""
    e = {k: Fraction(v) for k, v in exps.items() if v != 0}
    use_n = e.get("kg", 0) == 1 and e.get("s", 0) <= -1
    if use_n:
        e["kg"] -= 1
        e["m"] = e.get("m", Fraction(0)) - 1
        e["s"] = e.get("s", Fraction(0)) + 2
        e = {k: v for k, v in e.items() if v != 0}
    keys = ["kg", "m"] + sorted(k for k in e if k not in ("kg", "m", "s")) + ["s"]
    pos = ([("N", Fraction(1))] if use_n else []) + [(k, e[k]) for k in keys if e.get(k, 0) > 0]
    neg = [(k, -e[k]) for k in keys if e.get(k, 0) < 0]
    num = " ".join(_fmt_pow(k, v) for k, v in pos) or "1"
    if not neg:
        return num
    den = " ".join(_fmt_pow(k, v) for k, v in neg)
    return f"{num}/{den}" if len(neg) == 1 else f"{num}/({den})"


def derived_unit(input_unit: str, output_unit: str, order: int) -> str:
    """Unit of a feedforward parameter: ``input_unit * s^order / output_unit``.

    Examples: ``("N", "m", 2) -> "kg"``, ``("N m", "m", 2) -> "kg m"``,
    ``("N m", "rad", 2) -> "kg m^2"``, ``("N", "m", 0) -> "N/m"``,
    ``("N", "m", 1) -> "N s/m"``, ``("N", "m", 4) -> "kg s^2"`` (rad is dimensionless).
    """
    order = check_int("order", order, minimum=0)
    u = _parse_unit("input_unit", input_unit)
    r = _parse_unit("output_unit", output_unit)
    exps = dict(u)
    for k, v in r.items():
        exps[k] = exps.get(k, Fraction(0)) - v
    exps["s"] = exps.get("s", Fraction(0)) + order
    return _format_unit(exps)


# ---------------------------------------------------------------------------
# Parameters and structures
# ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Parameter:
    """One entry of a parameter matrix :math:`\\Theta_m` of eq. (38).

    Attributes
    ----------
    name : str
        Physical name after (53)-(56), e.g. ``"a21"``.
    index : int
        Position in the parameter vector theta.
    order : int
        Derivative order m of the basis function (0 = position, 2 = acceleration, ...).
    input : int
        0-based input index i (row of Theta_m).
    output : int
        0-based output index j: the reference ``r_j`` this term differentiates.
    unit : str
        Physical unit, ``input_unit * s^m / output_unit``.
    description : str
        E.g. ``"acceleration r_y -> T_z"``.
    """

    name: str
    index: int
    order: int
    input: int
    output: int
    unit: str
    description: str


def _letter(order: int) -> str:
    return ORDER_LETTERS.get(order, f"d{order}")


@STRUCTURES.add("diagonal", "Diagonal structure: each input compensates its own axis only.", equation="eq. (57)")
def diagonal_pairs(n: int) -> list[tuple[int, int]]:
    """The (input i, output j) pairs of the diagonal structure (57): ``i == j``."""
    return [(i, i) for i in range(n)]


@STRUCTURES.add("full", "Full structure with interaction (off-diagonal) terms.", equation="eq. (58)")
def full_pairs(n: int) -> list[tuple[int, int]]:
    """The (input i, output j) pairs of the full structure (58): every pair, sorted by i then j."""
    return [(i, j) for i in range(n) for j in range(n)]


class FeedforwardStructure:
    """A MIMO fixed-structure feedforward parameterisation F(theta), eq. (38).

    Parameters
    ----------
    pairs : "diagonal", "full" or sequence of (i, j)
        Which (input i, output j) entries of the Theta matrices are parameters:
        ``"diagonal"`` (57), ``"full"`` (58), or an explicit list of 0-based pairs
        (kept in (58) order: sorted by i, then j).
    orders : sequence of int, default (0, 1, 2, 4)
        Derivative orders of the basis functions (any subset, no repeats).
    n_axes : int, default 2
        n_u = n_y.
    input_names, output_names : sequence of str
        Names of the inputs (e.g. ``("F_y", "T_z")``) and outputs / reference axes
        (e.g. ``("y", "rz")``).
    input_units, output_units : sequence of str
        Units per input / output; parameter units are derived from them.

    Examples
    --------
    >>> s = FeedforwardStructure("full", orders=(2,))
    >>> s.names
    ('a11', 'a12', 'a21', 'a22')
    >>> s.parameter("a21").unit
    'kg m'
    """

    def __init__(
        self,
        pairs: str | Sequence[tuple[int, int]] = "diagonal",
        orders: Sequence[int] = (0, 1, 2, 4),
        *,
        n_axes: int = 2,
        input_names: Sequence[str] | None = None,
        output_names: Sequence[str] | None = None,
        input_units: Sequence[str] | None = None,
        output_units: Sequence[str] | None = None,
    ):
        n = check_int("n_axes", n_axes, minimum=1)
        orders_l = [check_int(f"orders[{k}]", m, minimum=0) for k, m in enumerate(orders)]
        if not orders_l:
            raise ValueError("orders must hold at least one derivative order; got []")
        if len(set(orders_l)) != len(orders_l):
            raise ValueError(f"orders must not repeat; got orders={orders_l}")
        defaults_in = ("F_y", "T_z") if n == 2 else tuple(f"u{i + 1}" for i in range(n))
        defaults_out = ("y", "rz") if n == 2 else tuple(f"y{i + 1}" for i in range(n))
        defaults_uin = ("N", "N m") if n == 2 else ("1",) * n
        defaults_uout = ("m", "rad") if n == 2 else ("1",) * n
        self.input_names = self._names("input_names", input_names, defaults_in, n)
        self.output_names = self._names("output_names", output_names, defaults_out, n)
        self.input_units = self._names("input_units", input_units, defaults_uin, n)
        self.output_units = self._names("output_units", output_units, defaults_uout, n)
        if isinstance(pairs, str):
            if pairs not in STRUCTURES:
                raise ValueError(f"pairs must be one of {STRUCTURES.names()} or a list of (i, j); got {pairs!r}")
            pl = STRUCTURES.create(pairs, n)
            self.kind = pairs
        else:
            pl = []
            for p in pairs:
                try:
                    i, j = (int(x) for x in p)
                except (TypeError, ValueError):
                    raise ValueError(f"pairs must hold (input i, output j) integer pairs; got {p!r}") from None
                if not (0 <= i < n and 0 <= j < n):
                    raise ValueError(f"pairs entries must lie in [0, n_axes={n}); got {p!r}")
                pl.append((i, j))
            if not pl:
                raise ValueError("pairs must hold at least one (i, j) pair; got []")
            if len(set(pl)) != len(pl):
                raise ValueError(f"pairs must not repeat; got {list(pairs)!r}")
            pl = sorted(pl)
            if pl == [(i, i) for i in range(n)]:
                self.kind = "diagonal"
            elif pl == [(i, j) for i in range(n) for j in range(n)]:
                self.kind = "full"
            else:
                self.kind = "custom"
        self.n_axes = n
        self.orders = tuple(orders_l)
        self.pairs = tuple(pl)
        sep = "" if n <= 9 else "_"
        params = []
        for i, j in self.pairs:
            for m in self.orders:
                name = f"{_letter(m)}{i + 1}{sep}{j + 1}"
                word = _ORDER_WORDS.get(m, f"derivative {m}")
                params.append(
                    Parameter(
                        name=name,
                        index=len(params),
                        order=m,
                        input=i,
                        output=j,
                        unit=derived_unit(self.input_units[i], self.output_units[j], m),
                        description=f"{word} r_{self.output_names[j]} -> {self.input_names[i]}",
                    )
                )
        self.parameters: tuple[Parameter, ...] = tuple(params)
        self._index = {p.name: p.index for p in params}

    @staticmethod
    def _names(arg: str, value: Sequence[str] | None, default: Sequence[str], n: int) -> tuple[str, ...]:
        if value is None:
            return tuple(default)
        if isinstance(value, str):
            raise TypeError(f"{arg} must be a sequence of {n} strings; got the string {value!r}")
        vals = tuple(str(v) for v in value)
        if len(vals) != n:
            raise ValueError(f"{arg} must have n_axes={n} entries; got {len(vals)}: {vals!r}")
        return vals

    # -- constructors -----------------------------------------------------
    @classmethod
    def diagonal(cls, orders: Sequence[int] = (0, 1, 2, 4), **kwargs: Any) -> "FeedforwardStructure":
        """Diagonal (conventional) structure, eq. (57)."""
        return cls("diagonal", orders, **kwargs)

    @classmethod
    def full(cls, orders: Sequence[int] = (0, 1, 2, 4), **kwargs: Any) -> "FeedforwardStructure":
        """Full structure with interaction terms, eq. (58)."""
        return cls("full", orders, **kwargs)

    # -- naming -----------------------------------------------------------
    @property
    def n_theta(self) -> int:
        """Number of parameters."""
        return len(self.parameters)

    @property
    def names(self) -> tuple[str, ...]:
        """Parameter names in theta order."""
        return tuple(p.name for p in self.parameters)

    @property
    def units(self) -> tuple[str, ...]:
        """Parameter units in theta order."""
        return tuple(p.unit for p in self.parameters)

    def index(self, name: str) -> int:
        """Index of a parameter by name (``"a21"``; ``"theta_a21"`` is accepted too)."""
        key = str(name)
        if key.startswith("theta_"):
            key = key[len("theta_"):]
        if key not in self._index:
            raise KeyError(f"name must be one of the structure's parameters {list(self.names)}; got {name!r}")
        return self._index[key]

    def parameter(self, name: str) -> Parameter:
        """The :class:`Parameter` of a name."""
        return self.parameters[self.index(name)]

    def __repr__(self) -> str:
        return (
            f"FeedforwardStructure({self.kind!r}, orders={self.orders}, n_axes={self.n_axes}, "
            f"n_theta={self.n_theta})"
        )

    # -- theta <-> values -------------------------------------------------
    def _check_theta(self, theta: Any) -> np.ndarray:
        th = check_finite_array("theta", theta, ndim=1)
        if th.size != self.n_theta:
            raise ValueError(f"theta must have length n_theta={self.n_theta}; got length {th.size}")
        return th

    def theta(
        self,
        values: Mapping[str, float] | None = None,
        *,
        matrices: Mapping[int, Any] | None = None,
    ) -> np.ndarray:
        """Build a parameter vector from names and/or physical matrices (unset entries 0).

        Parameters
        ----------
        values : mapping name -> float, optional
            E.g. ``{"a11": 0.2, "a21": 1.6e-3}``; applied after ``matrices``.
        matrices : mapping order -> ndarray (n_u, n_y), optional
            Physical matrices by derivative order, e.g. ``{0: K, 1: C, 2: M, 4: D}``;
            entries outside the structure are ignored, orders not in the structure too.
        """
        th = np.zeros(self.n_theta)
        if matrices is not None:
            for m, mat in matrices.items():
                A = check_finite_array(f"matrices[{m}]", mat)
                if A.shape != (self.n_axes, self.n_axes):
                    raise ValueError(
                        f"matrices[{m}] must have shape ({self.n_axes}, {self.n_axes}); got {A.shape}"
                    )
                for p in self.parameters:
                    if p.order == int(m):
                        th[p.index] = A[p.input, p.output]
        if values is not None:
            for k, v in values.items():
                th[self.index(k)] = float(v)
        if not np.all(np.isfinite(th)):
            raise ValueError("values must be finite; got non-finite parameter values")
        return th

    def as_dict(self, theta: Any) -> dict[str, float]:
        """``{name: value}`` of a parameter vector."""
        th = self._check_theta(theta)
        return {p.name: float(th[p.index]) for p in self.parameters}

    def matrices(self, theta: Any) -> dict[int, np.ndarray]:
        """The matrices :math:`\\Theta_m` (n_u x n_y) by order, zero outside the structure."""
        th = self._check_theta(theta)
        out = {m: np.zeros((self.n_axes, self.n_axes)) for m in self.orders}
        for p in self.parameters:
            out[p.order][p.input, p.output] = th[p.index]
        return out

    # -- basis functions ---------------------------------------------------
    def basis_from_axes(self, axis_bases: Sequence[Any]) -> np.ndarray:
        """Assemble the MIMO basis (57)/(58) from per-output SISO bases.

        Parameters
        ----------
        axis_bases : sequence of n_y arrays, each shape (N, len(orders))
            ``axis_bases[j][:, q]`` is :math:`\\xi^{orders[q]} r_j` (eq. 54-55), as returned
            by :func:`sdff.basis.basis_matrix`.

        Returns
        -------
        ndarray, shape (N, n_u, n_theta)
        """
        if len(axis_bases) != self.n_axes:
            raise ValueError(f"axis_bases must hold n_y={self.n_axes} arrays; got {len(axis_bases)}")
        arrs = [check_finite_array(f"axis_bases[{j}]", a) for j, a in enumerate(axis_bases)]
        N = arrs[0].shape[0] if arrs[0].ndim == 2 else -1
        for j, a in enumerate(arrs):
            if a.ndim != 2 or a.shape != (N, len(self.orders)):
                raise ValueError(
                    f"axis_bases[{j}] must have shape (N={N}, n_orders={len(self.orders)}); got {a.shape}"
                )
        Psi = np.zeros((N, self.n_axes, self.n_theta))
        q_of = {m: q for q, m in enumerate(self.orders)}
        for p in self.parameters:
            Psi[:, p.input, p.index] = arrs[p.output][:, q_of[p.order]]
        return Psi

    def basis(self, reference: Any, differentiator: Any, n_samples: int) -> np.ndarray:
        """MIMO basis :math:`\\Psi` of (57)/(58) for a multi-axis reference.

        Parameters
        ----------
        reference : sdff.trajectory.Reference
            One axis per output (a SISO trajectory is accepted when n_axes == 1).
        differentiator : sdff.differentiators.Differentiator
        n_samples : int

        Returns
        -------
        ndarray, shape (N, n_u, n_theta); ``u_ff = Psi @ theta``.
        """
        from sdff.basis import basis_matrix

        N = check_int("n_samples", n_samples, minimum=1)
        if hasattr(reference, "axis") and hasattr(reference, "n_axes"):
            if reference.n_axes != self.n_axes:
                raise ValueError(
                    f"reference must have n_axes={self.n_axes} axes; got {reference.n_axes}"
                )
            axes = [reference.axis(j) for j in range(self.n_axes)]
        elif self.n_axes == 1 and hasattr(reference, "derivative"):
            axes = [reference]
        else:
            raise TypeError(
                f"reference must be a Reference with {self.n_axes} axes; got {type(reference).__name__}"
            )
        return self.basis_from_axes([basis_matrix(a, self.orders, differentiator, N) for a in axes])

    def feedforward(self, Psi: Any, theta: Any) -> np.ndarray:
        """``u_ff = Psi theta`` (43): shape (N, n_u) from Psi (N, n_u, n_theta)."""
        th = self._check_theta(theta)
        P = np.asarray(Psi, dtype=float)
        if P.ndim != 3 or P.shape[1:] != (self.n_axes, self.n_theta):
            raise ValueError(
                f"Psi must have shape (N, n_u={self.n_axes}, n_theta={self.n_theta}); got {P.shape}"
            )
        return P @ th

    # -- display ----------------------------------------------------------
    def table(
        self,
        theta: Any = None,
        *,
        reference: Any = None,
        columns: Iterable[str] | None = None,
    ) -> str:
        """Readable table of the parameters (name, term, unit, value[, reference]).

        Parameters
        ----------
        theta : array_like, optional
            Values to print.
        reference : array_like, optional
            Second column of values (e.g. the physical/model values) to compare with.
        columns : iterable of str, optional
            Headers for the two value columns (default ``("value", "reference")``).
        """
        th = None if theta is None else self._check_theta(theta)
        ref = None if reference is None else self._check_theta(reference)
        heads = list(columns) if columns is not None else ["value", "reference"]
        header = ["#", "name", "term", "unit"]
        if th is not None:
            header.append(heads[0])
        if ref is not None:
            header.append(heads[1] if len(heads) > 1 else "reference")
        rows = [header]
        for p in self.parameters:
            row = [str(p.index), f"theta_{p.name}", p.description, p.unit]
            if th is not None:
                row.append(f"{th[p.index]: .6g}")
            if ref is not None:
                row.append(f"{ref[p.index]: .6g}")
            rows.append(row)
        widths = [max(len(r[c]) for r in rows) for c in range(len(rows[0]))]
        lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        title = f"{self.kind} feedforward structure, orders {list(self.orders)}, {self.n_theta} parameters"
        return title + "\n" + "\n".join(lines)


def stack_basis(Psi: Any) -> np.ndarray:
    """Lifted (stacked) basis ``(N * n_u, n_theta)`` from ``(N, n_u, n_theta)``, sample-major."""
    P = np.asarray(Psi, dtype=float)
    if P.ndim != 3:
        raise ValueError(f"Psi must have shape (N, n_u, n_theta); got shape {P.shape}")
    return P.reshape(P.shape[0] * P.shape[1], P.shape[2])


def unstack_basis(Psi_stacked: Any, n_u: int) -> np.ndarray:
    """Inverse of :func:`stack_basis`."""
    n_u = check_int("n_u", n_u, minimum=1)
    P = np.asarray(Psi_stacked, dtype=float)
    if P.ndim != 2 or P.shape[0] % n_u:
        raise ValueError(f"Psi_stacked must have shape (N * n_u, n_theta) with n_u={n_u}; got {P.shape}")
    return P.reshape(P.shape[0] // n_u, n_u, P.shape[1])
