"""Quintic swing splines (eqs. 13, 14): interpolation, C2 continuity, derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcam import swing


def _random_W(rng, n_sw):
    return jnp.asarray(rng.normal(size=(3 * n_sw, 6)))


def test_knot_values_are_interpolated_and_the_spline_is_c2():
    rng = np.random.default_rng(0)
    knots = swing.knot_times(0.7, 5)
    W = _random_W(rng, 5)
    for i, tk in enumerate(np.asarray(knots)):
        for eps in (-1e-12, 1e-12):  # both sides of an interior knot
            P, V, A = swing.quintic_rows(jnp.clip(tk + eps, 0.0, 0.7), knots)
            np.testing.assert_allclose(P @ W, W[3 * i], atol=1e-9)
            np.testing.assert_allclose(V @ W, W[3 * i + 1], atol=1e-9)
            np.testing.assert_allclose(A @ W, W[3 * i + 2], atol=1e-8)


def test_rows_are_derivatives_of_each_other():
    rng = np.random.default_rng(1)
    knots = swing.knot_times(0.9, 7)
    W = _random_W(rng, 7)
    h = 1e-6
    for t in rng.uniform(0.01, 0.89, 10):
        Pp, Vp, _ = swing.quintic_rows(t + h, knots)
        Pm, Vm, _ = swing.quintic_rows(t - h, knots)
        _, V, A = swing.quintic_rows(t, knots)
        np.testing.assert_allclose((Pp - Pm) @ W / (2 * h), V @ W, atol=1e-6)
        np.testing.assert_allclose((Vp - Vm) @ W / (2 * h), A @ W, atol=1e-4)


def test_each_segment_is_a_quintic_polynomial():
    rng = np.random.default_rng(2)
    knots = swing.knot_times(0.8, 5)
    W = np.asarray(_random_W(rng, 5))
    ts = np.linspace(0.2 + 1e-9, 0.4 - 1e-9, 12)  # second segment
    P = np.asarray(swing.sample_matrices(jnp.asarray(ts), knots)[0])
    coef = np.polyfit(ts, P @ W[:, 0], 5)
    np.testing.assert_allclose(np.polyval(coef, ts), P @ W[:, 0], atol=1e-10)
    assert abs(np.polyfit(ts, P @ W[:, 0], 6)[0]) < 1e-4 * np.max(np.abs(coef))


def test_initial_waypoints_reproduce_the_section_iii_swing():
    p0, p1 = jnp.array([0.0, 0.1, 0.0]), jnp.array([0.3, 0.12, 0.05])
    T, hgt = 0.7, 0.06
    W = swing.initial_waypoints(p0, p1, 0.0, 0.2, hgt, T, 5)
    knots = swing.knot_times(T, 5)
    P, V, A = swing.sample_matrices(jnp.linspace(0.0, T, 701), knots)
    x = P @ W
    np.testing.assert_allclose(x[0, :3], p0, atol=1e-12)
    np.testing.assert_allclose(x[-1, :3], p1, atol=1e-12)
    np.testing.assert_allclose((V @ W)[np.array([0, -1])], 0.0, atol=1e-12)  # lifts off and lands at rest
    np.testing.assert_allclose((A @ W)[np.array([0, -1])], 0.0, atol=1e-12)
    assert abs(float(jnp.max(x[:, 2])) - (0.05 + hgt)) < 1e-12  # apex at the knot T/2
    assert int(jnp.argmax(x[:, 2])) == 350
    np.testing.assert_allclose(x[:, 3:5], 0.0)  # flat foot
    assert np.all(np.diff(np.asarray(x[:, 0])) >= -1e-15)  # no overshoot forwards


@pytest.mark.parametrize("bad", [4, 1, 2.0, -3])
def test_n_sw_must_be_odd(bad):
    with pytest.raises(ValueError, match="n_sw"):
        swing.knot_times(0.7, bad)


def test_vmap_equals_loop():
    knots = swing.knot_times(0.7, 5)
    ts = jnp.linspace(0.0, 0.7, 9)
    batched = swing.sample_matrices(ts, knots)
    for i, t in enumerate(ts):
        for b, one in zip(batched, swing.quintic_rows(t, knots)):
            np.testing.assert_array_equal(b[i], one)
    f = jax.jit(swing.quintic_rows)
    f(0.1, knots)
    n0 = f._cache_size()
    f(0.3, swing.knot_times(0.9, 5))
    assert f._cache_size() == n0
