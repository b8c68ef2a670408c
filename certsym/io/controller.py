"""The Bayesian neural network controller: loading, forward passes, exact parameters.

Network (see ``examples/benchmarks/README.md``)::

    h0 = relu(x @ mW + mb)          # only when the fixed first layer mW, mb is present
    h1 = relu(h0 @ W_0 + b_0)       # h0 = x otherwise
    u  = h1 @ W_1 + b_1

Each parameter ``P`` in :data:`PARAM_NAMES` has a posterior mean (key ``mP``) and a standard
deviation (key ``dP``, absent or zero = deterministic). A ``dP`` stored as a 0-d scalar is
broadcast to the shape of ``mP``.

Bayesian parameters (the entries with std > 0) are addressed by a flat vector whose order is
fixed: ``W_0`` row-major (``W_0[i, j]`` is flat index ``i * H + j``), then ``b_0``, then ``W_1``
(row-major, i.e. ``W_1[j, 0]`` is index ``j``), then ``b_1``; within each parameter only the
entries with std > 0 appear, in increasing flat index. :attr:`BNN.bayes_index` lists them as
``(param name, flat index within that parameter)``.

All arrays are held as float64; the stored float32 values convert exactly, so
``Fraction(float(v))`` is the exact binary rational the file holds.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from certsym.checker.files import read_file, read_npz
from certsym.checker.limits import MAX_NPZ_BYTES
from certsym.checker.values import Malformed
from certsym.errors import CertsymError

PARAM_NAMES: tuple[str, ...] = ("W_0", "b_0", "W_1", "b_1")
FIXED_NAMES: tuple[str, ...] = ("mW", "mb")
ALLOWED_KEYS: frozenset[str] = frozenset(
    list(FIXED_NAMES) + ["m" + p for p in PARAM_NAMES] + ["d" + p for p in PARAM_NAMES]
)


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of the file's bytes."""
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for chunk in iter(lambda: fh.read(1 << 20), b""):
                h.update(chunk)
    except OSError as exc:
        raise CertsymError(f"cannot read {path}: {exc.strerror or exc}") from None
    return h.hexdigest()


def _relu(a):
    return np.maximum(a, 0.0)


def _to_float64(path: Path, key: str, arr: np.ndarray) -> np.ndarray:
    """Convert a stored array to float64, refusing anything that would not convert exactly."""
    if arr.dtype.kind == "f":
        if arr.dtype.itemsize > 8:
            raise CertsymError(f"{path}: key '{key}' has dtype {arr.dtype}; use float32 or float64")
        out = arr.astype(np.float64)
    elif arr.dtype.kind in "iu":
        out = arr.astype(np.float64)
        if arr.size and not np.array_equal(out.astype(arr.dtype), arr):
            raise CertsymError(f"{path}: key '{key}' holds integers not exactly representable as float64")
    else:
        raise CertsymError(f"{path}: key '{key}' has non-numeric dtype {arr.dtype}")
    if not np.all(np.isfinite(out)):
        raise CertsymError(f"{path}: key '{key}' contains NaN or infinite values")
    return out


def _nested_fractions(a: np.ndarray) -> Any:
    if a.ndim == 0:
        return Fraction(float(a))
    return [_nested_fractions(row) for row in a] if a.ndim > 1 else [Fraction(float(v)) for v in a]


def _nested_strings(obj: Any) -> Any:
    if isinstance(obj, Fraction):
        return str(obj)
    if isinstance(obj, list):
        return [_nested_strings(v) for v in obj]
    if isinstance(obj, dict):
        return {k: _nested_strings(v) for k, v in obj.items()}
    return obj


@dataclass(eq=False)
class BNN:
    """A one-hidden-layer ReLU BNN with mean-field Gaussian posterior.

    ``mean[P]`` / ``std[P]`` for P in :data:`PARAM_NAMES` are float64 arrays of shapes
    W_0: (n_inputs, hidden), b_0: (hidden,), W_1: (hidden, 1), b_1: (1,).
    ``mW`` (n_states, n_inputs) and ``mb`` (n_inputs,) are the optional fixed first layer.
    """

    n_states: int
    n_inputs: int
    hidden: int
    mean: dict[str, np.ndarray]
    std: dict[str, np.ndarray]
    mW: np.ndarray | None = None
    mb: np.ndarray | None = None
    path: str | None = None
    sha256: str | None = None
    bayes_index: list[tuple[str, int]] = field(init=False)

    def __post_init__(self) -> None:
        self.bayes_index = []
        for p in PARAM_NAMES:
            flat = self.std[p].ravel()
            self.bayes_index.extend((p, int(i)) for i in np.flatnonzero(flat > 0))
        # per-parameter (positions within the param, columns within the flat vector)
        self._scatter: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for p in PARAM_NAMES:
            cols = [k for k, (q, _) in enumerate(self.bayes_index) if q == p]
            pos = [self.bayes_index[k][1] for k in cols]
            self._scatter[p] = (np.asarray(pos, dtype=np.int64), np.asarray(cols, dtype=np.int64))

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path, n_states: int) -> "BNN":
        """Load and validate an NPZ weight file for a system with ``n_states`` states."""
        path = Path(path)
        if not path.exists():
            raise CertsymError(f"controller weights file {path} does not exist")
        if not path.is_file():
            raise CertsymError(f"controller weights file {path} is not a regular file")
        if not isinstance(n_states, (int, np.integer)) or n_states < 1:
            raise CertsymError(f"{path}: number of states must be a positive integer, got {n_states!r}")
        n_states = int(n_states)
        try:  # as the checker reads it: the zip directory and the array headers first (files.py)
            raw = read_npz(read_file(path, MAX_NPZ_BYTES, "controller weights file"), f"controller weights file {path}")
        except Malformed as exc:
            raise CertsymError(str(exc)) from None
        for key in raw:
            if key not in ALLOWED_KEYS:
                raise CertsymError(
                    f"{path}: unexpected key '{key}' (allowed: {', '.join(sorted(ALLOWED_KEYS))})"
                )
        for p in PARAM_NAMES:
            if "m" + p not in raw:
                raise CertsymError(f"{path}: required key 'm{p}' is missing")
        if ("mW" in raw) != ("mb" in raw):
            have, miss = ("mW", "mb") if "mW" in raw else ("mb", "mW")
            raise CertsymError(f"{path}: key '{have}' is present but '{miss}' is missing (fixed layer needs both)")
        arrs = {k: _to_float64(path, k, v) for k, v in raw.items()}

        def shape_err(key: str, want: str) -> CertsymError:
            return CertsymError(f"{path}: key '{key}' has shape {arrs[key].shape}, expected {want}")

        W0 = arrs["mW_0"]
        if W0.ndim != 2 or W0.shape[0] < 1 or W0.shape[1] < 1:
            raise shape_err("mW_0", "(n_inputs, hidden) with both >= 1")
        n_in, H = W0.shape
        if arrs["mb_0"].shape != (H,):
            raise shape_err("mb_0", f"({H},)")
        if arrs["mW_1"].shape != (H, 1):
            raise shape_err("mW_1", f"({H}, 1)")
        if arrs["mb_1"].shape != (1,):
            raise shape_err("mb_1", "(1,)")
        mW = mb = None
        if "mW" in arrs:
            mW, mb = arrs["mW"], arrs["mb"]
            if mW.ndim != 2 or mW.shape != (n_states, n_in):
                raise shape_err("mW", f"({n_states}, {n_in}) (n_states, rows of mW_0)")
            if mb.shape != (n_in,):
                raise shape_err("mb", f"({n_in},)")
        elif n_in != n_states:
            raise shape_err("mW_0", f"({n_states}, {H}): its rows must equal the {n_states} states")
        mean = {p: arrs["m" + p] for p in PARAM_NAMES}
        std = {}
        for p in PARAM_NAMES:
            key = "d" + p
            if key not in arrs:
                std[p] = np.zeros_like(mean[p])
                continue
            d = arrs[key]
            if d.ndim == 0:
                d = np.full(mean[p].shape, float(d))
            elif d.shape != mean[p].shape:
                raise shape_err(key, f"{mean[p].shape} (that of 'm{p}') or a scalar")
            if np.any(d < 0):
                raise CertsymError(f"{path}: key '{key}' has negative standard deviations")
            std[p] = d
        return cls(
            n_states=n_states,
            n_inputs=n_in,
            hidden=H,
            mean=mean,
            std=std,
            mW=mW,
            mb=mb,
            path=str(path),
            sha256=file_sha256(path),
        )

    # ------------------------------------------------------------------ Bayesian vector view
    @property
    def n_bayes(self) -> int:
        return len(self.bayes_index)

    @property
    def has_fixed_layer(self) -> bool:
        return self.mW is not None

    def mean_vector(self) -> np.ndarray:
        """Posterior means of the Bayesian weights, shape (n_bayes,), in :attr:`bayes_index` order."""
        return np.array([self.mean[p].ravel()[i] for p, i in self.bayes_index], dtype=np.float64)

    def std_vector(self) -> np.ndarray:
        """Posterior stds of the Bayesian weights, shape (n_bayes,), all > 0."""
        return np.array([self.std[p].ravel()[i] for p, i in self.bayes_index], dtype=np.float64)

    def params_from_vector(self, w: np.ndarray) -> dict[str, np.ndarray]:
        """Full parameter arrays with the Bayesian entries set from the flat vector ``w``."""
        w = np.asarray(w, dtype=np.float64)
        if w.shape != (self.n_bayes,):
            raise CertsymError(f"weight vector has shape {w.shape}, expected ({self.n_bayes},)")
        out = {}
        for p in PARAM_NAMES:
            pos, cols = self._scatter[p]
            a = self.mean[p].copy().ravel()
            a[pos] = w[cols]
            out[p] = a.reshape(self.mean[p].shape)
        return out

    def sample(self, rng: np.random.Generator | int | None, k: int) -> np.ndarray:
        """k flat Bayesian vectors drawn from the Gaussian posterior, shape (k, n_bayes)."""
        rng = np.random.default_rng(rng)
        z = rng.standard_normal((int(k), self.n_bayes))
        return self.mean_vector()[None, :] + self.std_vector()[None, :] * z

    # ------------------------------------------------------------------ numpy forward passes
    def _check_x(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 1:
            x = x[None, :]
        if x.ndim != 2 or x.shape[1] != self.n_states:
            raise CertsymError(f"states have shape {x.shape}, expected (N, {self.n_states})")
        return x

    def _first(self, x):
        """h0: the input of W_0 (works for numpy arrays of any leading shape)."""
        if self.mW is None:
            return x
        return _relu(x @ self.mW + self.mb)

    def forward(self, x: np.ndarray, params: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Network output at states x (N, n_states) (or one state (n_states,)) -> (N,).

        ``params`` maps any of :data:`PARAM_NAMES` to a full array (missing ones: the mean).
        """
        x = self._check_x(x)
        prm = dict(self.mean)
        if params:
            for k, v in params.items():
                if k not in self.mean:
                    raise CertsymError(f"unknown parameter '{k}' (expected one of {', '.join(PARAM_NAMES)})")
                v = np.asarray(v, dtype=np.float64)
                if v.shape != self.mean[k].shape:
                    raise CertsymError(f"parameter '{k}' has shape {v.shape}, expected {self.mean[k].shape}")
                prm[k] = v
        h1 = _relu(self._first(x) @ prm["W_0"] + prm["b_0"])
        return (h1 @ prm["W_1"] + prm["b_1"])[:, 0]

    def batch_params(self, W: np.ndarray) -> dict[str, np.ndarray]:
        """Full parameter arrays for S flat vectors: each array gets a leading axis of size S."""
        W = np.asarray(W, dtype=np.float64)
        if W.ndim != 2 or W.shape[1] != self.n_bayes:
            raise CertsymError(f"weight batch has shape {W.shape}, expected (S, {self.n_bayes})")
        S = W.shape[0]
        out = {}
        for p in PARAM_NAMES:
            pos, cols = self._scatter[p]
            a = np.broadcast_to(self.mean[p].ravel(), (S, self.mean[p].size)).copy()
            a[:, pos] = W[:, cols]
            out[p] = a.reshape((S,) + self.mean[p].shape)
        return out

    def forward_batch_weights(self, x: np.ndarray, W: np.ndarray, outer: bool | None = None) -> np.ndarray:
        """Outputs for S sampled flat vectors ``W`` (S, n_bayes), vectorized.

        - x (S, n) and not ``outer``: paired, sample s at state s -> (S,);
        - x (N, n) with N != S, or ``outer=True``: every sample at every state -> (S, N);
        - x (S, N, n): sample s at its own N states -> (S, N).
        """
        P = self.batch_params(W)
        S = P["W_0"].shape[0]
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 3:
            if x.shape[0] != S or x.shape[2] != self.n_states:
                raise CertsymError(f"states have shape {x.shape}, expected ({S}, N, {self.n_states})")
            h1 = _relu(np.einsum("sni,sih->snh", self._first(x), P["W_0"]) + P["b_0"][:, None, :])
            return np.einsum("snh,sh->sn", h1, P["W_1"][:, :, 0]) + P["b_1"][:, :1]
        x = self._check_x(x)
        if outer is None:
            outer = x.shape[0] != S
        h0 = self._first(x)
        if outer:
            h1 = _relu(np.einsum("ni,sih->snh", h0, P["W_0"]) + P["b_0"][:, None, :])
            return np.einsum("snh,sh->sn", h1, P["W_1"][:, :, 0]) + P["b_1"][:, :1]
        if x.shape[0] != S:
            raise CertsymError(f"paired evaluation needs {S} states, got {x.shape[0]}")
        h1 = _relu(np.einsum("si,sih->sh", h0, P["W_0"]) + P["b_0"])
        return np.einsum("sh,sh->s", h1, P["W_1"][:, :, 0]) + P["b_1"][:, 0]

    # ------------------------------------------------------------------ torch forward
    def torch_forward(self, x, params=None):
        """float64 torch forward pass (differentiable in ``x`` and ``params``).

        ``params`` is one of:
        - None: the posterior means; x (N, n) -> (N,);
        - a dict of full parameter tensors (missing names: the means), either unbatched
          (x (N, n) -> (N,)) or all with a leading batch axis S;
        - a flat Bayesian tensor (n_bayes,) (x (N, n) -> (N,)) or (S, n_bayes).
        Batched (size S): x (S, n) -> (S,) paired; x (S, N, n) -> (S, N).
        """
        import torch

        dt = torch.float64
        x = torch.as_tensor(x, dtype=dt)
        mean_t = {p: torch.as_tensor(self.mean[p], dtype=dt) for p in PARAM_NAMES}
        if params is None:
            prm, batched = mean_t, False
        elif isinstance(params, dict):
            prm = dict(mean_t)
            batched = None
            for k, v in params.items():
                if k not in mean_t:
                    raise CertsymError(f"unknown parameter '{k}' (expected one of {', '.join(PARAM_NAMES)})")
                v = torch.as_tensor(v, dtype=dt)
                b = v.dim() == mean_t[k].dim() + 1
                if batched is not None and b != batched:
                    raise CertsymError("torch_forward: mix of batched and unbatched parameter tensors")
                batched = b
                prm[k] = v
            batched = bool(batched)
            if batched:
                S = next(v.shape[0] for k, v in prm.items() if v.dim() == mean_t[k].dim() + 1)
                prm = {k: (v if v.dim() == mean_t[k].dim() + 1 else v.expand((S,) + tuple(v.shape)))
                       for k, v in prm.items()}
        else:
            w = torch.as_tensor(params, dtype=dt)
            batched = w.dim() == 2
            wb = w if batched else w[None, :]
            if wb.dim() != 2 or wb.shape[1] != self.n_bayes:
                raise CertsymError(f"weight tensor has shape {tuple(w.shape)}, expected (S, {self.n_bayes})")
            S = wb.shape[0]
            prm = {}
            for p in PARAM_NAMES:
                pos, cols = self._scatter[p]
                base = mean_t[p].reshape(-1).expand(S, -1).clone()
                if len(pos):
                    base[:, torch.as_tensor(pos)] = wb[:, torch.as_tensor(cols)]
                prm[p] = base.reshape((S,) + tuple(mean_t[p].shape))
            if not batched:
                prm = {p: v[0] for p, v in prm.items()}

        if self.mW is not None:
            mW = torch.as_tensor(self.mW, dtype=dt)
            mb = torch.as_tensor(self.mb, dtype=dt)
            h0 = torch.relu(x @ mW + mb)
        else:
            h0 = x
        if not batched:
            h1 = torch.relu(h0 @ prm["W_0"] + prm["b_0"])
            return (h1 @ prm["W_1"] + prm["b_1"])[..., 0]
        if x.dim() == 2:  # paired
            h1 = torch.relu(torch.einsum("si,sih->sh", h0, prm["W_0"]) + prm["b_0"])
            return torch.einsum("sh,sh->s", h1, prm["W_1"][:, :, 0]) + prm["b_1"][:, 0]
        h1 = torch.relu(torch.einsum("sni,sih->snh", h0, prm["W_0"]) + prm["b_0"][:, None, :])
        return torch.einsum("snh,sh->sn", h1, prm["W_1"][:, :, 0]) + prm["b_1"][:, :1]

    # ------------------------------------------------------------------ exact rationals
    def exact_parameters(self) -> dict[str, Any]:
        """Every stored value as an exact ``Fraction``, as nested lists shaped like the arrays.

        ``{"mW": ... | None, "mb": ... | None, "mean": {P: ...}, "std": {P: ...}}``.
        """
        return {
            "mW": None if self.mW is None else _nested_fractions(self.mW),
            "mb": None if self.mb is None else _nested_fractions(self.mb),
            "mean": {p: _nested_fractions(self.mean[p]) for p in PARAM_NAMES},
            "std": {p: _nested_fractions(self.std[p]) for p in PARAM_NAMES},
        }

    def exact_mean_vector(self) -> list[Fraction]:
        return [Fraction(float(v)) for v in self.mean_vector()]

    def exact_std_vector(self) -> list[Fraction]:
        return [Fraction(float(v)) for v in self.std_vector()]

    def to_json_exact(self) -> dict[str, Any]:
        """:meth:`exact_parameters` with every Fraction as a string ("p/q", or "p" when q = 1),
        plus ``"bayes_index"`` as ``[[name, flat index], ...]``."""
        out = _nested_strings(self.exact_parameters())
        out["bayes_index"] = [[p, i] for p, i in self.bayes_index]
        return out


def load_bnn(path: str | Path, n_states: int) -> BNN:
    """Alias of :meth:`BNN.load`."""
    return BNN.load(path, n_states)
