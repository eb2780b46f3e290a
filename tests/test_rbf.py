"""RBF kernels and RBFInterpolator: scipy agreement, exactness, safe gradients."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RBFInterpolator as ScipyRBF

import jaxmorph  # noqa: F401
from jaxmorph.rbf import COMPACT_KERNELS, KERNELS, RBFInterpolator, kernel_function

# (kernel, degree, sigma for Q=2, sigma for Q=3): kernel matrices kept below
# ~1e7 in condition number, so that two correct solvers agree to 1e-10.
SCIPY_CASES = [
    ("thin_plate_spline", 1, 1.0, 1.0),
    ("inverse_multiquadric", -1, 0.3, 0.5),
    ("inverse_multiquadric", 0, 0.3, 0.5),
    ("inverse_multiquadric", 1, 0.3, 0.5),
    ("gaussian", -1, 0.2, 0.3),
    ("gaussian", 1, 0.2, 0.3),
    ("multiquadric", 0, 0.15, 0.3),
    ("multiquadric", 1, 0.15, 0.3),
]


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    return {
        q: (rng.uniform(size=(60, q)), rng.normal(size=(60, 3)), rng.uniform(-0.1, 1.1, (400, q)))
        for q in (2, 3)
    }


@pytest.mark.parametrize("q", [2, 3])
@pytest.mark.parametrize("kernel,degree,sigma2,sigma3", SCIPY_CASES)
def test_agrees_with_scipy(data, q, kernel, degree, sigma2, sigma3):
    centers, values, x = data[q]
    sigma = sigma2 if q == 2 else sigma3
    ours = np.asarray(RBFInterpolator(centers, values, kernel=kernel, sigma=sigma, degree=degree)(x))
    ref = ScipyRBF(centers, values, kernel=kernel, epsilon=1.0 / sigma, degree=degree)(x)
    assert np.abs(ours - ref).max() <= 1e-10 * np.abs(ref).max()


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_interpolation_is_exact_at_centers_and_fits_scalars(data, kernel):
    centers, values, _ = data[3]
    interp = RBFInterpolator(centers, values, kernel=kernel, sigma=0.6)
    np.testing.assert_allclose(interp(centers), values, atol=1e-9 * np.abs(values).max())
    scalar = RBFInterpolator(centers, values[:, 0], kernel=kernel, sigma=0.6)
    out = scalar(centers)
    assert out.shape == (60,)
    np.testing.assert_allclose(out, values[:, 0], atol=1e-9 * np.abs(values).max())


@pytest.mark.parametrize("kernel", ["thin_plate_spline", "wendland_c2", "inverse_multiquadric"])
def test_degree_one_reproduces_affine_fields(data, kernel):
    centers, _, x = data[3]
    A = np.array([[0.3, -1.0, 2.0], [0.1, 0.2, 0.0], [-0.5, 0.4, 1.5]])
    b = np.array([0.2, -0.3, 1.0])
    interp = RBFInterpolator(centers, centers @ A.T + b, kernel=kernel, sigma=0.5, degree=1)
    np.testing.assert_allclose(interp(x), x @ A.T + b, atol=1e-11)
    # and a zero field stays exactly zero (identity morph)
    zero = RBFInterpolator(centers, np.zeros((60, 3)), kernel=kernel, sigma=0.5, degree=1)
    assert np.all(np.asarray(zero(x)) == 0.0)


def test_thin_plate_spline_ignores_sigma(data):
    centers, values, x = data[2]
    a = RBFInterpolator(centers, values, kernel="thin_plate_spline", sigma=0.1)(x)
    b = RBFInterpolator(centers, values, kernel="thin_plate_spline", sigma=7.0)(x)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def _reference_phi(name, r, s):
    q = r / s
    plus = np.maximum(1 - q, 0)
    return {
        "inverse_multiquadric": 1 / np.sqrt(q**2 + 1),
        "multiquadric": np.sqrt(q**2 + 1),
        "gaussian": np.exp(-(q**2)),
        "thin_plate_spline": np.where(r > 0, r**2 * np.log(np.where(r > 0, r, 1)), 0.0),
        "wendland_c0": plus**2,
        "wendland_c2": plus**4 * (1 + 4 * q),
        "wendland_c4": plus**6 * (35 * q**2 + 18 * q + 3) / 3,
    }[name]


@pytest.mark.parametrize("kernel", sorted(KERNELS))
def test_kernel_formula_and_finite_gradients(kernel):
    s = 0.8
    r = np.array([0.0, 1e-8, 0.1, 0.5, 0.79, 0.8, 0.81, 2.0])
    phi = kernel_function(kernel)
    np.testing.assert_allclose(phi(jnp.asarray(r**2), s), _reference_phi(kernel, r, s),
                               rtol=1e-14, atol=1e-300)
    center = jnp.array([0.1, -0.2, 0.3])
    direction = jnp.array([0.6, 0.0, 0.8])

    def at(x):
        return phi(jnp.sum((x - center) ** 2), s)

    for dist in (0.0, s):  # at the center and on the support radius
        g = jax.jacfwd(at)(center + dist * direction)
        h = jax.jacfwd(jax.jacfwd(at))(center + dist * direction)
        assert np.all(np.isfinite(np.asarray(g))), (kernel, dist)
        assert np.all(np.isfinite(np.asarray(h))) or kernel == "wendland_c0", (kernel, dist)
        gr = jax.grad(at)(center + dist * direction)
        assert np.all(np.isfinite(np.asarray(gr)))
    # radial derivative against finite differences away from the special points
    x0 = center + 0.4 * direction
    g = np.asarray(jax.grad(at)(x0))
    fd = (at(x0 + 1e-6 * direction) - at(x0 - 1e-6 * direction)) / 2e-6
    np.testing.assert_allclose(g @ np.asarray(direction), fd, rtol=1e-7)


@pytest.mark.parametrize("kernel", sorted(COMPACT_KERNELS))
def test_compact_kernels_vanish_beyond_sigma(kernel):
    rng = np.random.default_rng(1)
    centers = rng.uniform(-0.2, 0.2, size=(10, 3))
    values = rng.normal(size=(10, 3))
    interp = RBFInterpolator(centers, values, kernel=kernel, sigma=0.5)
    far = rng.normal(size=(200, 3))
    far = far / np.linalg.norm(far, axis=1, keepdims=True) * rng.uniform(0.9, 3.0, (200, 1))
    # every far point is at distance >= 0.9 - 0.2*sqrt(3) > 0.5 from all centers
    assert np.all(np.asarray(interp(far)) == 0.0)


def test_coincident_centers_are_named():
    c = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0, 0, 1.0]])
    with pytest.raises(ValueError, match=r"coincident points: indices \(1, 3\)"):
        RBFInterpolator(c, np.zeros((5, 3)), kernel="inverse_multiquadric")


def test_bad_arguments():
    c = np.eye(3)
    with pytest.raises(ValueError, match="kernel must be one of"):
        RBFInterpolator(c, np.zeros((3, 3)), kernel="cubic")
    with pytest.raises(ValueError, match=r"values must have shape \(3,\) or \(3, D\)"):
        RBFInterpolator(c, np.zeros((4, 3)))
    with pytest.raises(ValueError, match=r"centers must have shape"):
        RBFInterpolator(np.zeros((3, 3, 1)), np.zeros(3))
    with pytest.raises(ValueError, match="needs a polynomial of degree >= 1"):
        RBFInterpolator(np.eye(5, 3), np.zeros(5), kernel="thin_plate_spline", degree=0)
    with pytest.raises(ValueError, match="sigma must be positive"):
        RBFInterpolator(c, np.zeros(3), sigma=0.0)
    interp = RBFInterpolator(c, np.zeros(3))
    with pytest.raises(ValueError, match=r"points must have shape \(M, 3\)"):
        interp(np.zeros((4, 2)))


def test_chunked_evaluation_equals_one_block(data):
    centers, values, x = data[3]
    interp = RBFInterpolator(centers, values, kernel="wendland_c2", sigma=0.7, degree=1)
    whole = np.asarray(interp(x))
    chunked = np.asarray(interp(x, chunk_size=37))  # 400 = 10 x 37 + 30: padded last chunk
    np.testing.assert_allclose(chunked, whole, atol=1e-15)


def test_derivatives_match_finite_differences(data):
    centers, values, x = data[3]
    centers, values, x = centers[:20], values[:20], x[:5]
    kernel, sigma = "inverse_multiquadric", 0.6

    def f(c, v, pts):
        return RBFInterpolator(c, v, kernel=kernel, sigma=sigma, degree=1)(pts)

    jc, jv, jx = jax.jit(jax.jacfwd(f, argnums=(0, 1, 2)))(centers, values, x)
    f = jax.jit(f)  # compiled once for the finite differences (eager: one RBF solve op by op each)
    h = 1e-6
    for idx in [(0, 0), (7, 2), (19, 1)]:
        e = np.zeros(centers.shape)
        e[idx] = h
        fd = (np.asarray(f(centers + e, values, x)) - np.asarray(f(centers - e, values, x))) / (2 * h)
        np.testing.assert_allclose(np.asarray(jc)[:, :, idx[0], idx[1]], fd, atol=1e-6)
        e = np.zeros(values.shape)
        e[idx] = h
        fd = (np.asarray(f(centers, values + e, x)) - np.asarray(f(centers, values - e, x))) / (2 * h)
        np.testing.assert_allclose(np.asarray(jv)[:, :, idx[0], idx[1]], fd, atol=1e-7)
    for idx in [(0, 0), (4, 2)]:
        e = np.zeros(x.shape)
        e[idx] = h
        fd = (np.asarray(f(centers, values, x + e)) - np.asarray(f(centers, values, x - e))) / (2 * h)
        np.testing.assert_allclose(np.asarray(jx)[:, :, idx[0], idx[1]], fd, atol=1e-6)


def test_jit_and_vmap(data):
    centers, values, x = data[2]
    eager = RBFInterpolator(centers, values, kernel="gaussian", sigma=0.2)(x)
    jitted = jax.jit(lambda c, v, p: RBFInterpolator(c, v, kernel="gaussian", sigma=0.2)(p))(
        centers, values, x
    )
    np.testing.assert_allclose(jitted, eager, atol=1e-12)
    interp = RBFInterpolator(centers, values, kernel="gaussian", sigma=0.2)
    mapped = jax.vmap(lambda p: interp(p[None])[0])(jnp.asarray(x))
    np.testing.assert_allclose(mapped, eager, atol=1e-12)
    # a batch of value sets (e.g. several design vectors) under vmap
    batch = jnp.stack([values, 2 * values])
    out = jax.vmap(lambda v: RBFInterpolator(centers, v, kernel="gaussian", sigma=0.2)(x))(batch)
    np.testing.assert_allclose(out[1], 2 * np.asarray(eager), atol=1e-11)


def test_reverse_mode_matches_forward_mode(data):
    centers, values, x = data[3]
    centers, values, x = centers[:15], values[:15], x[:7]

    def loss(c, v, pts, sigma):
        out = RBFInterpolator(c, v, kernel="wendland_c2", sigma=sigma, degree=1)(pts)
        return jnp.sum(out**2)

    sigma = jnp.asarray(0.9)
    # compiled (eagerly each derivative ran op by op); the loss values for the finite
    # differences come from the same compiled value_and_grad
    value_and_grad = jax.jit(jax.value_and_grad(loss, argnums=(0, 1, 2, 3)))
    _, grads = value_and_grad(centers, values, x, sigma)
    fwd = jax.jit(jax.jacfwd(loss, argnums=(0, 1, 2, 3)))(centers, values, x, sigma)
    for g, f in zip(grads, fwd):
        np.testing.assert_allclose(g, f, rtol=1e-10, atol=1e-12)
    h = 1e-6
    fd = (value_and_grad(centers, values, x, sigma + h)[0]
          - value_and_grad(centers, values, x, sigma - h)[0]) / (2 * h)
    np.testing.assert_allclose(grads[3], fd, rtol=1e-6)


@pytest.mark.parametrize("kernel,second", [("wendland_c2", -20.0), ("wendland_c4", -56.0 / 3.0),
                                           ("gaussian", -2.0), ("inverse_multiquadric", -1.0)])
def test_second_derivatives_at_the_center_are_exact(kernel, second):
    sigma = 0.8
    phi = kernel_function(kernel)

    def f(x):
        return phi(jnp.sum(x**2), sigma)

    H = np.asarray(jax.hessian(f)(jnp.zeros(3)))
    np.testing.assert_allclose(H, np.eye(3) * second / sigma**2, rtol=1e-12, atol=1e-12)
    # and continuous: finite differences of the gradient next to the center
    x0 = jnp.array([1e-6, 0.0, 0.0])
    fd = (jax.grad(f)(x0 + jnp.array([1e-8, 0, 0])) - jax.grad(f)(x0 - jnp.array([1e-8, 0, 0]))) / 2e-8
    np.testing.assert_allclose(fd[0], second / sigma**2, rtol=1e-4)
