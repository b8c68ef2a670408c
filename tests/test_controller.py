import hashlib
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import torch

from certsym.io.controller import BNN, PARAM_NAMES, file_sha256, load_bnn
from certsym.errors import CertsymError

BENCH = Path(__file__).resolve().parents[1] / "examples" / "benchmarks"

# name -> (states, Bayesian weights, has fixed layer), from examples/benchmarks/README.md
EXPECTED = {
    "unstable_lds": (2, 17, False),
    "unstable_lds_all": (2, 97, True),
    "pendulum": (2, 17, False),
    "pendulum_all": (2, 97, True),
    "collision_avoidance": (3, 17, False),
    "collision_avoidance_all": (3, 129, True),
    "dubins_car": (2, 65, False),
    "oscillator": (2, 65, False),
    "academic_3d": (3, 81, False),
    "bicycle_steering": (3, 81, False),
    "chesi_4d": (4, 97, False),
    "lalo20": (7, 145, False),
}


def test_all_benchmarks_listed():
    assert sorted(p.stem for p in BENCH.glob("*.npz")) == sorted(EXPECTED)


def _hand_forward(bnn: BNN, x):
    """Plain-Python loops, straight from the README formula."""
    h0 = list(x)
    if bnn.mW is not None:
        m = bnn.mW.shape[1]
        h0 = [max(0.0, sum(x[i] * bnn.mW[i, j] for i in range(len(x))) + bnn.mb[j]) for j in range(m)]
    W0, b0, W1, b1 = (bnn.mean[p] for p in PARAM_NAMES)
    h1 = [max(0.0, sum(h0[i] * W0[i, j] for i in range(len(h0))) + b0[j]) for j in range(W0.shape[1])]
    return sum(h1[j] * W1[j, 0] for j in range(len(h1))) + b1[0]


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_benchmark_load_and_forward(name):
    n, k, fixed = EXPECTED[name]
    path = BENCH / f"{name}.npz"
    bnn = BNN.load(path, n)
    assert bnn.n_states == n and bnn.hidden == 16
    assert bnn.n_inputs == (2 * n if fixed else n)
    assert bnn.has_fixed_layer == fixed
    assert bnn.mean["W_0"].shape == (bnn.n_inputs, 16) and bnn.mean["b_0"].shape == (16,)
    assert bnn.mean["W_1"].shape == (16, 1) and bnn.mean["b_1"].shape == (1,)
    for p in PARAM_NAMES:
        assert bnn.mean[p].dtype == np.float64 and bnn.std[p].shape == bnn.mean[p].shape
        assert np.all(bnn.std[p] >= 0)
    assert bnn.n_bayes == k
    assert bnn.mean_vector().shape == (k,) and np.all(bnn.std_vector() > 0)
    assert bnn.sha256 == hashlib.sha256(path.read_bytes()).hexdigest() == file_sha256(path)

    rng = np.random.default_rng(1)
    x = rng.uniform(-2, 2, size=(3, n))
    y = bnn.forward(x)
    assert y.shape == (3,)
    for i in range(3):
        assert y[i] == pytest.approx(_hand_forward(bnn, x[i]), rel=1e-12, abs=1e-12)

    # torch agrees with numpy: at the mean, and for sampled weights
    yt = bnn.torch_forward(torch.tensor(x)).numpy()
    np.testing.assert_allclose(yt, y, rtol=1e-12, atol=1e-12)
    W = bnn.sample(rng, 4)
    xs = rng.uniform(-2, 2, size=(4, n))
    yb = bnn.forward_batch_weights(xs, W)
    np.testing.assert_allclose(bnn.torch_forward(torch.tensor(xs), torch.tensor(W)).numpy(), yb,
                               rtol=1e-12, atol=1e-12)


def test_bayes_index_order_and_vector_roundtrip():
    bnn = BNN.load(BENCH / "pendulum.npz", 2)  # only W_1 and b_1 are Bayesian
    assert bnn.bayes_index == [("W_1", j) for j in range(16)] + [("b_1", 0)]
    assert np.all(bnn.std["W_0"] == 0) and np.all(bnn.std["b_0"] == 0)
    np.testing.assert_array_equal(bnn.mean_vector()[:16], bnn.mean["W_1"][:, 0])
    bnn = BNN.load(BENCH / "oscillator.npz", 2)
    names = [p for p, _ in bnn.bayes_index]
    assert names == ["W_0"] * 32 + ["b_0"] * 16 + ["W_1"] * 16 + ["b_1"]
    # row-major W_0: flat index i*H + j
    assert bnn.mean_vector()[1] == bnn.mean["W_0"][0, 1]
    assert bnn.mean_vector()[16] == bnn.mean["W_0"][1, 0]
    prm = bnn.params_from_vector(bnn.mean_vector())
    for p in PARAM_NAMES:
        np.testing.assert_array_equal(prm[p], bnn.mean[p])


def test_scalar_zero_std_is_deterministic():
    bnn = BNN.load(BENCH / "collision_avoidance.npz", 3)  # dW_0, db_0 stored as scalar 0
    assert bnn.std["W_0"].shape == (3, 16) and np.all(bnn.std["W_0"] == 0)
    assert {p for p, _ in bnn.bayes_index} == {"W_1", "b_1"}


def test_sample_and_batch_forward():
    bnn = BNN.load(BENCH / "unstable_lds_all.npz", 2)
    rng = np.random.default_rng(0)
    W = bnn.sample(rng, 20000)
    assert W.shape == (20000, bnn.n_bayes)
    np.testing.assert_allclose(W.mean(0), bnn.mean_vector(), atol=5 * 0.05 / np.sqrt(20000) * 1.5)
    np.testing.assert_allclose(W.std(0), bnn.std_vector(), rtol=0.05)
    W = W[:6]
    x = rng.uniform(-1, 1, size=(6, 2))
    paired = bnn.forward_batch_weights(x, W)
    ref = np.array([bnn.forward(x[s:s + 1], bnn.params_from_vector(W[s]))[0] for s in range(6)])
    np.testing.assert_allclose(paired, ref, rtol=1e-13, atol=1e-13)
    xn = rng.uniform(-1, 1, size=(5, 2))
    outer = bnn.forward_batch_weights(xn, W)
    assert outer.shape == (6, 5)
    ref = np.array([bnn.forward(xn, bnn.params_from_vector(W[s])) for s in range(6)])
    np.testing.assert_allclose(outer, ref, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(bnn.forward_batch_weights(x, W, outer=True),
                               np.array([bnn.forward(x, bnn.params_from_vector(W[s])) for s in range(6)]),
                               rtol=1e-13, atol=1e-13)
    x3 = rng.uniform(-1, 1, size=(6, 4, 2))
    per = bnn.forward_batch_weights(x3, W)
    ref = np.array([bnn.forward(x3[s], bnn.params_from_vector(W[s])) for s in range(6)])
    np.testing.assert_allclose(per, ref, rtol=1e-13, atol=1e-13)
    # torch: per-sample state sets, and gradients flow into the weights
    Wt = torch.tensor(W, requires_grad=True)
    out = bnn.torch_forward(torch.tensor(x3), Wt)
    np.testing.assert_allclose(out.detach().numpy(), per, rtol=1e-12, atol=1e-12)
    out.sum().backward()
    assert Wt.grad is not None and Wt.grad.shape == W.shape
    # torch with an (unbatched) dict of full params
    prm = bnn.params_from_vector(W[0])
    yt = bnn.torch_forward(torch.tensor(xn), {p: torch.tensor(v) for p, v in prm.items()})
    np.testing.assert_allclose(yt.numpy(), bnn.forward(xn, prm), rtol=1e-12, atol=1e-12)


def test_exact_parameters_are_exact():
    bnn = BNN.load(BENCH / "pendulum_all.npz", 2)
    ex = bnn.exact_parameters()
    raw = np.load(BENCH / "pendulum_all.npz")
    for p in PARAM_NAMES:
        m32 = raw["m" + p]
        fr = np.array(ex["mean"][p], dtype=object)
        assert fr.shape == m32.shape
        for idx in np.ndindex(m32.shape):
            f = fr[idx]
            assert isinstance(f, Fraction)
            assert f == Fraction(float(m32[idx]))  # the float32 value, exactly
            assert float(f) == float(m32[idx])
            assert f.denominator & (f.denominator - 1) == 0  # dyadic
        np.testing.assert_array_equal(np.array(ex["std"][p], dtype=object).astype(float), raw["d" + p])
    assert np.array(ex["mW"], dtype=object).shape == (2, 4)
    # 0.05 as float32 is not 1/20
    s = ex["std"]["b_1"][0]
    assert s != Fraction(1, 20) and s == Fraction(float(np.float32(0.05)))
    js = bnn.to_json_exact()
    assert Fraction(js["std"]["b_1"][0]) == s
    assert all(isinstance(v, str) for v in js["mean"]["b_0"])
    assert js["mW"][0][0] == "1" and js["bayes_index"][0] == ["W_0", 0]
    assert [Fraction(v) for v in js["mean"]["W_0"][0]] == ex["mean"]["W_0"][0]
    assert bnn.exact_mean_vector() == [Fraction(float(v)) for v in bnn.mean_vector()]
    assert BNN.load(BENCH / "pendulum.npz", 2).exact_parameters()["mW"] is None


# ------------------------------------------------------------------ bad inputs
def _good_arrays(n=2, H=3):
    rng = np.random.default_rng(0)
    f = np.float32
    return {
        "mW_0": rng.normal(size=(n, H)).astype(f), "mb_0": rng.normal(size=H).astype(f),
        "mW_1": rng.normal(size=(H, 1)).astype(f), "mb_1": rng.normal(size=1).astype(f),
        "dW_1": np.full((H, 1), 0.1, f), "db_1": np.full(1, 0.1, f),
    }


def _write(tmp_path, arrays, name="w.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def test_good_temp_file_loads(tmp_path):
    bnn = load_bnn(_write(tmp_path, _good_arrays()), 2)
    assert bnn.n_bayes == 4 and bnn.hidden == 3


@pytest.mark.parametrize(
    "mutate, key",
    [
        (lambda a: a.__setitem__("mb_0", np.array([1.0, np.nan, 0.0], np.float32)), "mb_0"),
        (lambda a: a.__setitem__("dW_1", np.array([[0.1], [np.inf], [0.1]], np.float32)), "dW_1"),
        (lambda a: a.__setitem__("mW_1", np.zeros((3, 2), np.float32)), "mW_1"),
        (lambda a: a.__setitem__("mb_0", np.zeros(4, np.float32)), "mb_0"),
        (lambda a: a.__setitem__("mb_1", np.zeros((1, 1), np.float32)), "mb_1"),
        (lambda a: a.__setitem__("db_1", np.zeros(2, np.float32)), "db_1"),
        (lambda a: a.__setitem__("mW_0", np.zeros((3, 3), np.float32)), "mW_0"),  # 3 inputs, 2 states
        (lambda a: a.pop("mW_0"), "mW_0"),
        (lambda a: a.pop("mb_1"), "mb_1"),
        (lambda a: a.__setitem__("db_1", np.array([-0.1], np.float32)), "db_1"),
        (lambda a: a.__setitem__("mW", np.eye(2, dtype=np.float32)), "mb"),  # mW without mb
        (lambda a: a.update(mW=np.eye(2, 4, dtype=np.float32), mb=np.zeros(4, np.float32)), "mW"),
        (lambda a: a.__setitem__("mb_0", np.array(["a", "b", "c"])), "mb_0"),
        (lambda a: a.__setitem__("dW0", np.zeros((2, 3), np.float32)), "dW0"),
    ],
)
def test_bad_npz(tmp_path, mutate, key):
    arrays = _good_arrays()
    mutate(arrays)
    path = _write(tmp_path, arrays)
    with pytest.raises(CertsymError) as ei:
        BNN.load(path, 2)
    msg = str(ei.value)
    assert "\n" not in msg and str(path) in msg and f"'{key}'" in msg


def test_fixed_layer_shapes(tmp_path):
    a = _good_arrays(n=4)
    a.update(mW=np.concatenate([np.eye(2), -np.eye(2)], 1).astype(np.float32), mb=np.zeros(4, np.float32))
    bnn = BNN.load(_write(tmp_path, a), 2)
    assert bnn.n_inputs == 4 and bnn.n_states == 2
    with pytest.raises(CertsymError, match="'mW'"):
        BNN.load(_write(tmp_path, a, "b.npz"), 3)


def test_missing_and_non_npz_files(tmp_path):
    with pytest.raises(CertsymError, match="does not exist"):
        BNN.load(tmp_path / "nope.npz", 2)
    junk = tmp_path / "junk.npz"
    junk.write_text("this is not a zip archive\n")
    with pytest.raises(CertsymError, match="cannot read as NPZ"):
        BNN.load(junk, 2)
    npy = tmp_path / "single.npy"
    np.save(npy, np.zeros(3))
    with pytest.raises(CertsymError, match="cannot read as NPZ"):
        BNN.load(npy, 2)
    obj = tmp_path / "obj.npz"
    a = _good_arrays()
    a["mb_0"] = np.array([{"x": 1}, None, 3], dtype=object)
    np.savez(obj, **a)
    with pytest.raises(CertsymError, match="'mb_0': dtype object"):
        BNN.load(obj, 2)
    with pytest.raises(CertsymError, match="is not a regular file"):
        BNN.load(tmp_path, 2)


def test_bad_call_arguments():
    bnn = BNN.load(BENCH / "oscillator.npz", 2)
    with pytest.raises(CertsymError):
        bnn.forward(np.zeros((3, 3)))
    with pytest.raises(CertsymError):
        bnn.forward(np.zeros((3, 2)), {"W_0": np.zeros((3, 3))})
    with pytest.raises(CertsymError):
        bnn.forward_batch_weights(np.zeros((3, 2)), np.zeros((3, 5)))
    with pytest.raises(CertsymError):
        bnn.params_from_vector(np.zeros(3))
