"""MIMO fixed-structure feedforward (38), (53)-(58): names, units, basis layout, tables."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from sdff.basis import basis_matrix
from sdff.differentiators import make_differentiator
from sdff.structure import FeedforwardStructure, derived_unit, stack_basis, unstack_basis
from sdff.trajectory import Reference, ZeroTrajectory, plan_point_to_point

TS = 1 / 128


def test_full_structure_names_follow_eq56_58():
    s = FeedforwardStructure.full()
    assert s.names == (
        "p11", "v11", "a11", "s11", "p12", "v12", "a12", "s12",
        "p21", "v21", "a21", "s21", "p22", "v22", "a22", "s22",
    )
    a21 = s.parameter("a21")
    assert (a21.order, a21.input, a21.output) == (2, 1, 0)  # r_y -> T_z
    assert a21.description == "acceleration r_y -> T_z"
    assert s.index("theta_a21") == s.index("a21") == 10
    assert s.kind == "full" and s.n_theta == 16


def test_diagonal_structure_eq57():
    s = FeedforwardStructure.diagonal()
    assert s.names == ("p11", "v11", "a11", "s11", "p22", "v22", "a22", "s22")
    assert s.kind == "diagonal"
    assert FeedforwardStructure([(1, 1), (0, 0)]).kind == "diagonal"
    c = FeedforwardStructure([(1, 0), (0, 0)], orders=(2,))
    assert c.kind == "custom" and c.names == ("a11", "a21")


def test_units_from_axes_and_order():
    s = FeedforwardStructure.full()
    expected = {
        "a11": "kg", "a12": "kg m", "a21": "kg m", "a22": "kg m^2",
        "p11": "N/m", "v11": "N s/m", "s11": "kg s^2", "p22": "N m", "v22": "N m s",
        "s22": "kg m^2 s^2", "p21": "N", "s21": "kg m s^2",
    }
    for name, unit in expected.items():
        assert s.parameter(name).unit == unit, name
    assert derived_unit("A", "m", 2) == "A s^2/m"
    assert derived_unit("N", "mm", 1) == "N s/mm"


def test_many_axes_and_orders_names():
    s = FeedforwardStructure.full(orders=(3, 5), n_axes=10)
    assert s.names[0] == "j1_1" and s.names[1] == "d51_1"
    assert s.parameter("j10_2").input == 9
    assert s.n_theta == 200


def _axis_bases(rng, N, n_axes, n_orders):
    return [rng.normal(size=(N, n_orders)) for _ in range(n_axes)]


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_axes=st.integers(1, 3),
       orders=st.lists(st.integers(0, 4), min_size=1, max_size=4, unique=True),
       full=st.booleans())
def test_basis_is_F_theta_r(seed, n_axes, orders, full):
    """u_ff = Psi theta equals sum_m Theta_m xi^m r (38) for any structure and orders."""
    rng = np.random.default_rng(seed)
    s = FeedforwardStructure("full" if full else "diagonal", orders, n_axes=n_axes)
    N = 7
    bases = _axis_bases(rng, N, n_axes, len(orders))
    Psi = s.basis_from_axes(bases)
    assert Psi.shape == (N, n_axes, s.n_theta)
    theta = rng.normal(size=s.n_theta)
    u = s.feedforward(Psi, theta)
    mats = s.matrices(theta)
    expected = np.zeros((N, n_axes))
    for q, m in enumerate(orders):
        xi_r = np.column_stack([bases[j][:, q] for j in range(n_axes)])  # (N, n_y)
        expected += xi_r @ mats[m].T
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12)
    # stacked form: sample-major rows k * n_u + i
    P2 = stack_basis(Psi)
    np.testing.assert_allclose(P2 @ theta, u.reshape(-1), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(unstack_basis(P2, n_axes), Psi)
    # round trip theta -> matrices -> theta
    np.testing.assert_allclose(s.theta(matrices=mats), theta)
    assert s.as_dict(theta) == dict(zip(s.names, map(float, theta)))


def test_basis_blocks_eq58_with_differentiator():
    ry = plan_point_to_point(1e-3, 4, v_max=1.5e-3, a_max=1e-2, j_max=0.1, s_max=2.0, t_start=0.1)
    rz = plan_point_to_point(2e-3, 2, v_max=5e-3, a_max=2e-2, t_start=0.2)
    ref = Reference([ry, rz])
    diff = make_differentiator("multirate", TS)
    s = FeedforwardStructure.full()
    N = 160
    Psi = s.basis(ref, diff, N)
    Py = basis_matrix(ry, s.orders, diff, N)
    Pz = basis_matrix(rz, s.orders, diff, N)
    Z = np.zeros_like(Py)
    # (58): [[Psi_y, Psi_Rz, 0, 0], [0, 0, Psi_y, Psi_Rz]]
    np.testing.assert_array_equal(Psi[:, 0, :], np.hstack([Py, Pz, Z, Z]))
    np.testing.assert_array_equal(Psi[:, 1, :], np.hstack([Z, Z, Py, Pz]))
    d = FeedforwardStructure.diagonal().basis(ref, diff, N)
    np.testing.assert_array_equal(d[:, 0, :], np.hstack([Py, Z]))
    np.testing.assert_array_equal(d[:, 1, :], np.hstack([Z, Pz]))
    # R_z = 0: its columns vanish
    P0 = s.basis(Reference([ry, ZeroTrajectory()]), diff, N)
    for name in ("p12", "v12", "a12", "s12", "p22", "v22", "a22", "s22"):
        assert not np.any(P0[:, :, s.index(name)])


def test_theta_from_names_and_matrices_and_table():
    s = FeedforwardStructure.full(orders=(0, 2))
    M = np.array([[0.2, 1.6e-3], [1.6e-3, 4.2e-3]])
    th = s.theta({"p11": 70.0}, matrices={2: M, 4: np.ones((2, 2))})
    assert th[s.index("a21")] == pytest.approx(1.6e-3) and th[s.index("p11")] == 70.0
    assert th[s.index("p22")] == 0.0
    tab = s.table(th, reference=th * 2, columns=("learned", "model"))
    assert "theta_a21" in tab and "kg m^2" in tab and "learned" in tab and "model" in tab
    assert "acceleration r_y -> T_z" in tab
    assert len(tab.splitlines()) == 2 + 1 + s.n_theta


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(pairs="upper"), "pairs must be"),
        (dict(orders=()), "orders must hold"),
        (dict(orders=(2, 2)), "orders must not repeat"),
        (dict(orders=(-1,)), r"orders\[0\]"),
        (dict(pairs=[(0, 2)]), "pairs entries"),
        (dict(pairs=[(0, 0), (0, 0)]), "pairs must not repeat"),
        (dict(input_names=("a",)), "input_names must have n_axes=2"),
        (dict(input_units=("N", "N m%")), "unit like"),
    ],
)
def test_bad_structure_input(kwargs, match):
    with pytest.raises((ValueError, TypeError), match=match):
        FeedforwardStructure(**kwargs)


def test_bad_theta_and_basis_input():
    s = FeedforwardStructure.diagonal(orders=(2,))
    with pytest.raises(ValueError, match="theta must have length n_theta=2"):
        s.as_dict([1.0])
    with pytest.raises(KeyError, match="name must be one of"):
        s.index("a21")
    with pytest.raises(ValueError, match=r"Psi must have shape \(N, n_u=2, n_theta=2\)"):
        s.feedforward(np.zeros((3, 2, 5)), [1.0, 2.0])
    with pytest.raises(ValueError, match="axis_bases must hold n_y=2"):
        s.basis_from_axes([np.zeros((3, 1))])
    with pytest.raises(ValueError, match="reference must have n_axes=2"):
        s.basis(Reference([ZeroTrajectory()], names=("y",)), make_differentiator("backward", TS), 4)
    with pytest.raises(ValueError, match=r"matrices\[2\] must have shape"):
        s.theta(matrices={2: np.eye(3)})
