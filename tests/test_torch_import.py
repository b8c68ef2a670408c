"""`certsym import-torch` (issue 9): PyTorch BNNs as certsym's NPZ, every float32 value the same
binary value (compared as bits), and the NPZ network's forward pass equal to torch's mean
network."""

import os
import stat
import subprocess
import sys

import numpy as np
import pytest
import torch

import certsym
from certsym.errors import CertsymError
from certsym.io.controller import BNN


class BayesLinear(torch.nn.Module):
    """A layer in the bayesian-torch / Blitz style: mean and rho, sigma = log1p(exp(rho))."""

    def __init__(self, n_in, n_out, gen):
        super().__init__()
        self.weight_mu = torch.nn.Parameter(torch.randn(n_out, n_in, generator=gen))
        self.weight_rho = torch.nn.Parameter(torch.randn(n_out, n_in, generator=gen) - 4)
        self.bias_mu = torch.nn.Parameter(torch.randn(n_out, generator=gen))
        self.bias_rho = torch.nn.Parameter(torch.randn(n_out, generator=gen) - 4)

    def mean(self, x):
        return x @ self.weight_mu.T + self.bias_mu


class Net(torch.nn.Module):
    def __init__(self, n_in=2, hidden=16, seed=0):
        super().__init__()
        gen = torch.Generator().manual_seed(seed)
        self.fc1, self.fc2 = BayesLinear(n_in, hidden, gen), BayesLinear(hidden, 1, gen)

    def mean(self, x):
        return self.fc2.mean(torch.relu(self.fc1.mean(x)))[:, 0]


def bits(a) -> np.ndarray:
    a = a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else np.asarray(a)
    return a.view(np.uint32 if a.dtype == np.float32 else np.uint64)


def sigma(rho):
    return torch.log1p(torch.exp(rho))


def test_a_torch_bnn_imports_bit_for_bit(tmp_path):
    net = Net()
    torch.save(net.state_dict(), tmp_path / "net.pt")
    r = certsym.import_torch(tmp_path / "net.pt", tmp_path / "net.npz")
    assert "fc1, fc2" in r.description and "16 hidden units" in r.description
    with np.load(tmp_path / "net.npz") as npz:
        assert sorted(npz.files) == ["dW_0", "dW_1", "db_0", "db_1", "mW_0", "mW_1", "mb_0", "mb_1"]
        assert all(npz[k].dtype == np.float32 for k in npz.files)
        for key, t in (("mW_0", net.fc1.weight_mu.T), ("dW_0", sigma(net.fc1.weight_rho).T),
                       ("mb_0", net.fc1.bias_mu), ("db_0", sigma(net.fc1.bias_rho)),
                       ("mW_1", net.fc2.weight_mu.T), ("dW_1", sigma(net.fc2.weight_rho).T),
                       ("mb_1", net.fc2.bias_mu), ("db_1", sigma(net.fc2.bias_rho))):
            assert np.array_equal(bits(npz[key]), bits(t.contiguous())), key
    bnn = BNN.load(tmp_path / "net.npz", 2)
    # the loader's exact values are the torch floats (float32 -> float64 is exact)
    assert np.array_equal(bnn.mean["W_0"], net.fc1.weight_mu.detach().T.double().numpy())
    assert np.array_equal(bnn.std["W_1"], sigma(net.fc2.weight_rho).detach().T.double().numpy())
    assert bnn.n_bayes == 2 * 16 + 16 + 16 + 1
    # the forward pass at the mean: the same network (float64 on both sides)
    x = torch.randn(500, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    want = Net().double()
    want.load_state_dict(net.state_dict())
    assert np.allclose(bnn.forward(x.numpy()), want.mean(x).detach().numpy(), rtol=1e-13, atol=1e-13)
    # and the float32 torch network agrees to float32 accuracy
    assert np.allclose(bnn.forward(x.numpy()), net.mean(x.float()).detach().numpy(), rtol=1e-5, atol=1e-5)
    assert stat.S_IMODE(os.stat(tmp_path / "net.npz").st_mode) == 0o666 & ~_umask()


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m


def test_pyro_autonormal_parameters(tmp_path):
    """The param store's constrained values (GUIDE.locs.SITE, GUIDE.scales.SITE), and the guide's
    state_dict (scales.SITE_unconstrained, scale = softplus)."""
    gen = torch.Generator().manual_seed(3)
    shapes = {"fc1.weight": (8, 3), "fc1.bias": (8,), "fc2.weight": (1, 8), "fc2.bias": (1,)}
    locs = {k: torch.randn(*s, generator=gen) for k, s in shapes.items()}
    raw = {k: torch.randn(*s, generator=gen) - 3 for k, s in shapes.items()}
    store = {**{f"AutoNormal.locs.{k}": v for k, v in locs.items()},
             **{f"AutoNormal.scales.{k}": torch.nn.functional.softplus(v) for k, v in raw.items()}}
    guide_state = {**{f"locs.{k}": v for k, v in locs.items()}, **{f"scales.{k}_unconstrained": v for k, v in raw.items()}}
    for name, state in (("store", store), ("guide", guide_state)):
        r = certsym.import_torch(state, tmp_path / f"{name}.npz")
        assert r.description.startswith("Pyro AutoNormal parameters")
        with np.load(tmp_path / f"{name}.npz") as npz:
            assert np.array_equal(bits(npz["mW_0"]), bits(locs["fc1.weight"].T.contiguous()))
            assert np.array_equal(bits(npz["dW_1"]), bits(torch.nn.functional.softplus(raw["fc2.weight"]).T.contiguous()))
            assert np.array_equal(bits(npz["db_0"]), bits(torch.nn.functional.softplus(raw["fc1.bias"])))
        BNN.load(tmp_path / f"{name}.npz", 3)


def test_other_conventions_and_a_fixed_layer(tmp_path):
    """torchbnn's log_sigma, a deterministic first layer (the fixed layer, as in the _all
    benchmarks), deterministic biases, and certsym's own names."""
    gen = torch.Generator().manual_seed(5)
    fixed = torch.cat([torch.eye(2), -torch.eye(2)]).float()             # 4 x 2: [x, -x]
    state = {"pre.weight": fixed, "pre.bias": torch.zeros(4),
             "h.weight_mu": torch.randn(16, 4, generator=gen), "h.weight_log_sigma": torch.randn(16, 4, generator=gen) - 5,
             "h.bias_mu": torch.randn(16, generator=gen),
             "out.weight_mu": torch.randn(1, 16, generator=gen), "out.weight_sigma": torch.rand(1, 16, generator=gen),
             "out.bias_mu": torch.randn(1, generator=gen)}
    r = certsym.import_torch(state, tmp_path / "all.npz")
    with np.load(tmp_path / "all.npz") as npz:
        assert np.array_equal(bits(npz["mW"]), bits(fixed.T.contiguous())) and "db_0" not in npz.files
        assert np.array_equal(bits(npz["dW_0"]), bits(torch.exp(state["h.weight_log_sigma"]).T.contiguous()))
    bnn = BNN.load(tmp_path / "all.npz", 2)
    assert bnn.has_fixed_layer and bnn.n_bayes == 64 + 16
    x = np.random.default_rng(0).normal(size=(50, 2))
    h = np.maximum(np.maximum(x @ fixed.T.double().numpy(), 0) @ state["h.weight_mu"].T.double().numpy()
                   + state["h.bias_mu"].double().numpy(), 0)
    assert np.allclose(bnn.forward(x), (h @ state["out.weight_mu"].T.double().numpy())[:, 0]
                       + float(state["out.bias_mu"]), rtol=1e-12, atol=1e-12)
    named = {"W_0_mu": torch.randn(2, 16, generator=gen), "W_0_sigma": torch.rand(2, 16, generator=gen),
             "b_0_mu": torch.zeros(16), "W_1_mu": torch.randn(16, 1, generator=gen), "b_1_mu": torch.zeros(1)}
    certsym.import_torch(named, tmp_path / "named.npz")
    assert np.array_equal(BNN.load(tmp_path / "named.npz", 2).std["W_0"], named["W_0_sigma"].double().numpy())
    with pytest.raises(CertsymError, match="expected two layers"):
        certsym.import_torch({"a.weight": torch.zeros(3, 2), "a.bias": torch.zeros(3)}, tmp_path / "x.npz")
    with pytest.raises(CertsymError, match="certsym needs 1"):
        certsym.import_torch({"a.weight": torch.zeros(3, 2), "a.bias": torch.zeros(3),
                              "b.weight": torch.zeros(2, 3), "b.bias": torch.zeros(2)}, tmp_path / "x.npz")


def test_the_command_line(tmp_path):
    net = Net(seed=7)
    torch.save(net.state_dict(), tmp_path / "net.pt")
    run = lambda *a: subprocess.run([sys.executable, "-m", "certsym", "import-torch", *map(str, a)],  # noqa: E731
                                    capture_output=True, text=True, timeout=300)
    r = run(tmp_path / "net.pt", "-o", tmp_path / "w.npz")
    assert r.returncode == 0 and "16 hidden units, 65 Bayesian weights" in r.stdout, r.stderr
    assert BNN.load(tmp_path / "w.npz", 2).n_bayes == 65
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    r = run(tmp_path / "junk.pt", "-o", tmp_path / "j.npz")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "weights_only" in r.stderr
