"""`certsym import-torch`: a PyTorch one-hidden-layer ReLU BNN as certsym's NPZ
(examples/benchmarks/README.md, "Controller weights"), every float as the same binary value.

Accepted (a dict of tensors: a state_dict, a .pt file of one loaded with
torch.load(weights_only=True), or an nn.Module, whose state_dict is taken), per layer PREFIX:
- mean: PREFIX.weight_mu | PREFIX.mu_weight | PREFIX.weight_loc, and the same for bias;
- std:  PREFIX.weight_sigma | PREFIX.sigma_weight | PREFIX.weight_std (as stored),
        PREFIX.weight_rho | PREFIX.rho_weight: sigma = log1p(exp(rho)) computed by torch in the
        tensor's dtype (the softplus of bayesian-torch and Blitz),
        PREFIX.weight_log_sigma: sigma = exp(log_sigma) by torch (torchbnn);
- a deterministic layer: PREFIX.weight, PREFIX.bias (nn.Linear), std 0;
- Pyro AutoNormal: GUIDE.locs.SITE and GUIDE.scales.SITE, the constrained values of the param
  store ({k: v for k, v in pyro.get_param_store().items()}), with the sites PREFIX.weight and
  PREFIX.bias; or the guide's own state_dict, locs.SITE and scales.SITE_unconstrained, where
  scale = softplus(unconstrained) by torch (AutoNormal's default softplus_positive constraint);
- certsym's names: W_0_mu, W_0_sigma, b_0_mu, ... (certsym's layout, W_0 inputs x hidden), or
  the NPZ keys themselves (mW_0, dW_0, ..., mW, mb).
torch layers (weight of shape out x in) are transposed to certsym's W (in x out), which moves
values without changing them. The layers are taken in the order of the keys: hidden then output
(out = 1), or a deterministic first layer before them (the fixed layer mW, mb, applied with a
ReLU); `layers` and `fixed` name them explicitly. A parameter without std is deterministic."""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from certsym.errors import CertsymError
from certsym.io.certificate import atomic_write_bytes
from certsym.io.controller import BNN

MEAN = ("{p}.{w}_mu", "{p}.mu_{w}", "{p}.{w}_loc")
STD = ("{p}.{w}_sigma", "{p}.sigma_{w}", "{p}.{w}_std")
RHO = ("{p}.{w}_rho", "{p}.rho_{w}")
LOG_SIGMA = ("{p}.{w}_log_sigma",)


@dataclass(frozen=True)
class ImportResult:
    path: Path
    arrays: dict            # the NPZ's arrays (numpy, the tensors' dtype)
    description: str


def _numpy(t) -> np.ndarray:
    return t.detach().cpu().numpy().copy()


def state_of(model) -> dict:
    """The tensors of a path (torch.load, weights_only), an nn.Module or a dict."""
    import torch
    if isinstance(model, (str, Path)):
        try:
            model = torch.load(model, map_location="cpu", weights_only=True)
        except Exception as exc:  # noqa: BLE001  (torch.load raises many kinds on a bad file)
            raise CertsymError(f"{model}: cannot load with torch.load(weights_only=True) ({type(exc).__name__}: "
                               f"{str(exc).splitlines()[0][:200] if str(exc) else ''})") from None
    if isinstance(model, torch.nn.Module):
        model = model.state_dict()
    if not isinstance(model, dict) or not all(isinstance(v, torch.Tensor) for v in model.values()):
        raise CertsymError("expected a state_dict: a dict of tensors (or an nn.Module, or a .pt file of one)")
    return dict(model)


def _pyro(state: dict) -> dict:
    """Pyro AutoNormal keys -> PREFIX.weight_mu / PREFIX.weight_sigma (constrained scales)."""
    import torch
    out = {}
    for key, t in state.items():
        head, sep, site = key.partition("locs.")
        if sep and (not head or head.endswith(".")):
            out[f"{site}_mu"] = t
            continue
        head, sep, site = key.partition("scales.")
        if sep and (not head or head.endswith(".")):
            if site.endswith("_unconstrained"):
                out[site[: -len("_unconstrained")] + "_sigma"] = torch.nn.functional.softplus(t)
            else:
                out[f"{site}_sigma"] = t
    return out


def _layer(state: dict, prefix: str) -> dict:
    """{"W": (mean, std or None), "b": (...)} of one layer, in certsym's layout (in x out)."""
    import torch
    out = {}
    for w, short in (("weight", "W"), ("bias", "b")):
        find = lambda forms: next((state[f.format(p=prefix, w=w)] for f in forms if f.format(p=prefix, w=w) in state),  # noqa: E731
                                  None)
        mean, std = find(MEAN), find(STD)
        if std is None and (rho := find(RHO)) is not None:
            std = torch.log1p(torch.exp(rho))
        if std is None and (log_sigma := find(LOG_SIGMA)) is not None:
            std = torch.exp(log_sigma)
        if mean is None:
            mean = state.get(f"{prefix}.{w}")
        if mean is None:
            raise CertsymError(f"layer {prefix!r}: no mean for its {w} (keys: {', '.join(sorted(state)[:12])})")
        mean = _numpy(mean)
        std = None if std is None else _numpy(std)
        if std is not None and std.shape != mean.shape:
            raise CertsymError(f"layer {prefix!r}: the std of its {w} has shape {std.shape}, the mean {mean.shape}")
        if w == "weight":
            mean, std = mean.T.copy(), None if std is None else std.T.copy()
        out[short] = (mean, std)
    return out


def _prefixes(state: dict) -> list[str]:
    """Layer prefixes in the order of the keys (keys PREFIX.NAME with NAME a known parameter)."""
    known = {"weight", "bias"} | {f.format(p="", w=w)[1:] for forms in (MEAN, STD, RHO, LOG_SIGMA)
                                  for f in forms for w in ("weight", "bias")}
    seen = []
    for key in state:
        p, _, last = key.rpartition(".")
        if p and last in known and p not in seen:
            seen.append(p)
    return seen


def _certsym_names(state: dict) -> dict | None:
    """The NPZ's own keys, or W_0_mu / W_0_sigma ... (certsym's layout)."""
    if all(f"m{p}" in state for p in ("W_0", "b_0", "W_1", "b_1")):
        return {k: _numpy(v) for k, v in state.items()}
    if all(f"{p}_mu" in state for p in ("W_0", "b_0", "W_1", "b_1")):
        out = {}
        for p in ("W_0", "b_0", "W_1", "b_1"):
            out["m" + p] = _numpy(state[f"{p}_mu"])
            if f"{p}_sigma" in state:
                out["d" + p] = _numpy(state[f"{p}_sigma"])
        for k in ("mW", "mb"):
            if k in state:
                out[k] = _numpy(state[k])
        return out
    return None


def arrays_of(model, layers: tuple[str, str] | None = None, fixed: str | None = None) -> tuple[dict, str]:
    """(the NPZ's arrays, a description of what was read)."""
    state = state_of(model)
    direct = _certsym_names(state)
    if direct is not None:
        return direct, "certsym's parameter names"
    pyro = _pyro(state)
    kind = "Pyro AutoNormal parameters" if pyro else "layers with mean and std tensors"
    state = pyro or state
    found = _prefixes(state)
    if layers is None:
        rest = [p for p in found if p != fixed]
        if fixed is None and len(rest) == 3:
            fixed, rest = rest[0], rest[1:]
        if len(rest) != 2:
            raise CertsymError(f"expected two layers (hidden, output) or a deterministic first layer and two, found "
                               f"{len(found)}: {', '.join(found) or 'none'} (name them with --layers FIRST,SECOND)")
        layers = tuple(rest)
    hidden, output = (_layer(state, p) for p in layers)
    arrays = {}
    for k, (name, part) in enumerate((("0", hidden), ("1", output))):
        for short in ("W", "b"):
            mean, std = part[short]
            arrays[f"m{short}_{name}"] = mean
            if std is not None:
                arrays[f"d{short}_{name}"] = std
    if arrays["mW_1"].shape[1] != 1:
        raise CertsymError(f"the output layer {layers[1]!r} has {arrays['mW_1'].shape[1]} outputs, certsym needs 1")
    if fixed is not None:
        f = _layer(state, fixed)
        if f["W"][1] is not None or f["b"][1] is not None:
            raise CertsymError(f"the first layer {fixed!r} has a std: certsym's fixed layer is deterministic")
        arrays["mW"], arrays["mb"] = f["W"][0], f["b"][0]
    bayes = sum(int(np.count_nonzero(v)) for k, v in arrays.items() if k.startswith("d"))
    return arrays, (f"{kind}: {', '.join(([fixed] if fixed else []) + list(layers))}; "
                    f"{arrays['mW_0'].shape[1]} hidden units, {bayes} Bayesian weights")


def import_torch(model, output, layers=None, fixed=None) -> ImportResult:
    """Write the NPZ of a PyTorch BNN (see the module text) atomically and load it back with
    certsym's loader (BNN.load) to confirm it is a valid controller file."""
    arrays, description = arrays_of(model, layers, fixed)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write_bytes(output, buf.getvalue())
    n_states = arrays["mW"].shape[0] if "mW" in arrays else arrays["mW_0"].shape[0]
    BNN.load(output, n_states)
    return ImportResult(Path(output), arrays, description)
