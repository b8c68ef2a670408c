"""Provenance against `--system FILE` (docs/CERTIFICATE.md, "Checker verdict"): the sha256 of
the TOML and of the NPZ it names match barrier.system.sha256, the TOML's tables equal the raw
strings (numbers written as TOML numbers read as the strings of their text, as the generator
stores them), and the NPZ holds exactly the certificate's network (a missing dP is 0, a 0-d dP
applies to every entry). Files are read within the limits (files.py); the NPZ's arrays only
when its sha256 matched."""

import hashlib
import os

from .files import exact, read_file, read_npz, read_toml
from .limits import MAX_NPZ_BYTES
from .network import PARAMS, Network
from .values import Malformed, shown

RAW_KEYS = ("name", "title", "states", "control", "dynamics", "domain", "initial", "unsafe")


def check_system_file(sysraw, path: str, reasons: list) -> bytes | None:
    """The certificate's raw system is the system file, and the hashes match it and its weights.
    Returns the weights file's bytes when its sha256 matched (None otherwise)."""
    sha = sysraw.get("sha256") if isinstance(sysraw.get("sha256"), dict) else {}
    try:
        data, toml = read_toml(path)
    except Malformed as exc:
        reasons.append(str(exc))
        return None
    where = f"system file {shown(path)}"
    if hashlib.sha256(data).hexdigest() != sha.get("system"):
        reasons.append(f"{where}: sha256 differs from barrier.system.sha256.system")
    for key in RAW_KEYS:
        if toml.get(key) != sysraw.get(key):
            reasons.append(f"{where}: {key!r} differs from barrier.system")
    weights = toml["controller"].get("weights") if isinstance(toml.get("controller"), dict) else None
    if not isinstance(weights, str):
        reasons.append(f"{where}: no controller.weights")
        return None
    wpath = os.path.join(os.path.dirname(os.path.abspath(path)), weights)
    try:
        wdata = read_file(wpath, MAX_NPZ_BYTES, "weights file")
    except Malformed as exc:
        reasons.append(str(exc))
        return None
    if hashlib.sha256(wdata).hexdigest() != sha.get("weights"):
        reasons.append(f"weights file {shown(wpath)}: sha256 differs from barrier.system.sha256.weights")
        return None
    return wdata


def check_npz(N: Network, data: bytes, reasons: list, what: str = "weights file") -> None:
    """The NPZ file holds exactly the certificate's network (each float as its exact value)."""
    try:
        raw = read_npz(data, what)
    except Malformed as exc:
        reasons.append(str(exc))
        return
    want = {} if N.fixed is None else {"mW": ((len(N.fixed[0]), N.n_in), [q for row in N.fixed[0] for q in row],
                                              "fixed_layer"), "mb": ((N.n_in,), N.fixed[1], "fixed_layer")}
    for p in PARAMS:
        want |= {"m" + p: (N.shape[p], N.mean[p], f"mean.{p}"), "d" + p: (N.shape[p], N.std[p], f"std.{p}")}
    if set(raw) - set(want):
        reasons.append(f"{what}: unexpected keys {shown(sorted(set(raw) - set(want)))}")
        return
    for key, (shape, vals, name) in want.items():
        if key not in raw:
            if key[0] == "m":  # a missing dP is 0
                reasons.append(f"{what}: key {key!r} missing")
                continue
            got_shape, got = shape, [0] * len(vals)
        elif raw[key].dtype.kind == "f" and raw[key].dtype.itemsize > 8:
            reasons.append(f"{what}: key {key!r} has dtype {raw[key].dtype}")
            continue
        else:
            try:
                got_shape, got = raw[key].shape, exact(raw[key])
            except (ValueError, OverflowError):
                reasons.append(f"{what}: key {key!r} holds NaN or infinite values")
                continue
            if key[0] == "d" and got_shape == ():  # a scalar std applies to every entry
                got_shape, got = shape, got * len(vals)
        if got_shape != shape or got != vals:
            reasons.append(f"{what}: {key} differs from weights.network.{name}")
