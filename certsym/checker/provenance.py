"""Provenance against `--system FILE` (docs/CERTIFICATE.md, "Checker verdict"): the sha256 of
the TOML and of the NPZ it names match barrier.system.sha256, the TOML's tables equal the raw
strings, and the NPZ holds exactly the certificate's network (a missing dP is 0, a 0-d dP
applies to every entry)."""

import hashlib
import os
import tomllib
from fractions import Fraction

import numpy as np

from .network import PARAMS, Network


def check_system_file(sysraw, path: str, reasons: list) -> str | None:
    """The certificate's raw system is the system file, and the hashes match it and its weights.
    Returns the path of the weights NPZ the file names (None if it names none or is unreadable)."""
    sha = sysraw.get("sha256") if isinstance(sysraw.get("sha256"), dict) else {}
    try:
        with open(path, "rb") as fh:
            data = fh.read()
        toml = tomllib.loads(data.decode("utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        reasons.append(f"system file {path}: cannot read ({exc})")
        return None
    if hashlib.sha256(data).hexdigest() != sha.get("system"):
        reasons.append(f"system file {path}: sha256 differs from barrier.system.sha256.system")
    weights = toml["controller"].get("weights") if isinstance(toml.get("controller"), dict) else None
    wpath = None
    if not isinstance(weights, str):
        reasons.append(f"system file {path}: no controller.weights")
    else:
        wpath = os.path.join(os.path.dirname(os.path.abspath(path)), weights)
        try:
            with open(wpath, "rb") as fh:
                if hashlib.sha256(fh.read()).hexdigest() != sha.get("weights"):
                    reasons.append(f"weights file {wpath}: sha256 differs from barrier.system.sha256.weights")
        except OSError as exc:
            reasons.append(f"weights file {wpath}: cannot read ({exc})")
    for key in ("name", "title", "states", "control", "dynamics", "domain", "initial", "unsafe"):
        if toml.get(key) != sysraw.get(key):
            reasons.append(f"system file {path}: {key!r} differs from barrier.system")
    return wpath


def check_npz(N: Network, path: str, reasons: list) -> None:
    """The NPZ file holds exactly the certificate's network (each float as its exact value)."""
    what = f"weights file {path}"
    try:
        with np.load(path, allow_pickle=False) as npz:
            raw = {k: np.asarray(npz[k]) for k in npz.files}
    except Exception as exc:  # noqa: BLE001  (numpy raises many kinds on a bad file)
        reasons.append(f"{what}: cannot read as NPZ ({type(exc).__name__}: {exc})")
        return
    want = {} if N.fixed is None else {"mW": ((len(N.fixed[0]), N.n_in), [q for row in N.fixed[0] for q in row],
                                              "fixed_layer"), "mb": ((N.n_in,), N.fixed[1], "fixed_layer")}
    for p in PARAMS:
        want |= {"m" + p: (N.shape[p], N.mean[p], f"mean.{p}"), "d" + p: (N.shape[p], N.std[p], f"std.{p}")}
    if set(raw) - set(want):
        reasons.append(f"{what}: unexpected keys {sorted(set(raw) - set(want))}")
        return
    for key, (shape, vals, name) in want.items():
        if key not in raw:
            if key[0] == "m":  # a missing dP is 0
                reasons.append(f"{what}: key {key!r} missing")
                continue
            got_shape, got = shape, [Fraction(0)] * len(vals)
        elif raw[key].dtype.kind not in "fiu" or (raw[key].dtype.kind == "f" and raw[key].dtype.itemsize > 8):
            reasons.append(f"{what}: key {key!r} has dtype {raw[key].dtype}")
            continue
        else:
            try:
                got_shape, got = raw[key].shape, [Fraction(x) for x in raw[key].ravel().tolist()]  # exact
            except (ValueError, OverflowError):
                reasons.append(f"{what}: key {key!r} holds NaN or infinite values")
                continue
            if key[0] == "d" and got_shape == ():  # a scalar std applies to every entry
                got_shape, got = shape, got * len(vals)
        if got_shape != shape or got != vals:
            reasons.append(f"{what}: {key} differs from weights.network.{name}")
