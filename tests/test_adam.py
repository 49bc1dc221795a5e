"""The one reader and writer of Dr.Jit's Adam state (mi_claygs.train.adam), held against a NumPy
Adam: a Dr.Jit release that changes its private layout or its update fails here."""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.train import adam


def numpy_adam(x: np.ndarray, grads: list[np.ndarray], lr: float, b1: float = 0.9, b2: float = 0.999,
               eps: float = 1e-8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kingma and Ba's Adam with bias correction folded into the step (as Dr.Jit): x, m, v."""
    m, v = np.zeros_like(x, np.float64), np.zeros_like(x, np.float64)
    x = x.astype(np.float64)
    for t, g in enumerate(grads, 1):
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        step = lr * np.sqrt(1 - b2 ** t) / (1 - b1 ** t)
        x = x - step * m / (np.sqrt(v) + eps)
    return x, m, v


def adam_with_history(value: np.ndarray, steps: int = 3, lr: float = 0.05):
    """An Adam holding ``x`` after a few steps of sum(w x^2), whose gradient 2 w x differs per row;
    with the gradients it took."""
    opt = mi.ad.Adam(lr=lr)
    opt["x"] = mi.TensorXf(value)
    w = np.arange(value.size, dtype=np.float32).reshape(value.shape) + 1
    grads = []
    for _ in range(steps):
        grads.append(2 * w * np.array(opt["x"]))
        dr.backward(dr.sum(opt["x"] * opt["x"] * mi.TensorXf(w), axis=None))
        opt.step()
    return opt, grads


def test_the_layout_matches_a_numpy_adam(variant):
    value = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    opt, grads = adam_with_history(value)
    x, m, v = numpy_adam(value, grads, 0.05)
    state = adam.moments(opt, "x")
    assert state.step.tolist() == [3] and state.lr is None
    np.testing.assert_allclose(state.m, m.ravel(), rtol=1e-4, atol=1e-7)   # float32 EMAs
    np.testing.assert_allclose(state.v, v.ravel(), rtol=1e-4, atol=1e-9)
    np.testing.assert_allclose(np.array(opt["x"]).ravel(), x.ravel(), rtol=1e-4, atol=1e-6)


def test_set_moments_continues_as_if_never_stopped(variant):
    value = np.random.default_rng(1).normal(size=(4, 2)).astype(np.float32)
    a, _ = adam_with_history(value, steps=4)
    b, _ = adam_with_history(value, steps=2)
    # b restarts from a's state (as a resumed run does): the next step must be a's next step.
    b["x"] = a["x"]
    adam.set_moments(b, "x", adam.moments(a, "x"))
    for opt in (a, b):
        dr.backward(dr.sum(opt["x"] * opt["x"], axis=None))
        opt.step()
    np.testing.assert_array_equal(np.array(a["x"]), np.array(b["x"]))
    np.testing.assert_array_equal(adam.moments(a, "x").m, adam.moments(b, "x").m)


def test_resize_carries_moments_step_and_learning_rate(variant):
    value = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    opt, _ = adam_with_history(value)
    opt.set_learning_rate({"x": 0.01})
    before = adam.moments(opt, "x")
    m0, v0 = before.m.reshape(5, 3), before.v.reshape(5, 3)
    assert np.abs(m0).min() > 0

    # What resize works around: assigning a differently sized value resets the state.
    plain, _ = adam_with_history(value)
    plain["x"] = mi.TensorXf(np.zeros((7, 3), np.float32))
    assert np.all(adam.moments(plain, "x").m == 0)

    index = np.array([4, 0, 2, 2, -1, 1])   # reorder, duplicate, drop row 3, one fresh row
    new = np.asarray(opt["x"])[np.maximum(index, 0)]
    adam.resize(opt, "x", new, index)
    after = adam.moments(opt, "x")
    m1, v1 = after.m.reshape(6, 3), after.v.reshape(6, 3)
    ok = index >= 0
    np.testing.assert_array_equal(m1[ok], m0[index[ok]])
    np.testing.assert_array_equal(v1[ok], v0[index[ok]])
    assert np.all(m1[~ok] == 0) and np.all(v1[~ok] == 0)
    assert after.step.tolist() == before.step.tolist() == [3]
    assert after.lr == pytest.approx(0.01)
    np.testing.assert_array_equal(np.array(opt["x"]), new)
    # ... and the optimiser keeps working on the new size.
    dr.backward(dr.sum(opt["x"] * opt["x"], axis=None))
    opt.step()
    assert np.array(opt["x"]).shape == (6, 3)


def test_reset_keeps_the_parameters_learning_rate(variant):
    opt, _ = adam_with_history(np.ones((3,), np.float32))
    opt.set_learning_rate({"x": 0.02})
    adam.reset(opt, "x")
    state = adam.moments(opt, "x")
    assert state.step.tolist() == [0] and not state.m.any() and not state.v.any()
    assert state.lr == pytest.approx(0.02)


def test_an_unknown_layout_is_named(variant):
    opt, _ = adam_with_history(np.ones((3,), np.float32))
    value, promoted, lr, extra = opt.state["x"]
    opt.state["x"] = (value, promoted, lr, extra[:3])
    with pytest.raises(adam.AdamLayoutError, match="drjit>=1.5,<1.6"):
        adam.moments(opt, "x")
