"""Certificate files: the versioned JSON of docs/CERTIFICATE.md, written atomically.

Only exact strings go into the claim sections ("barrier", "weights"); `validate_exact`
refuses a float anywhere in them before anything is written.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from certsym.errors import CertsymError

FORMAT = "certsym-certificate"
SCHEMA_VERSION = 2          # 2 = 1 + barrier.level_set ("sos" or "cover"); 1 is still read
SCHEMA_PATH = Path(__file__).parent / "schema" / "certificate.schema.json"


def assemble(barrier: dict, meta: dict, weights: dict | None = None) -> dict:
    """A certificate: the header, the barrier section, the weights section (optional), meta."""
    cert = {"format": FORMAT, "schema_version": SCHEMA_VERSION, "barrier": barrier}
    if weights is not None:
        cert["weights"] = weights
    cert["meta"] = meta
    return cert


def validate_exact(obj, where: str = "certificate") -> None:
    """No JSON float (or NaN) may appear in a claim section."""
    if isinstance(obj, float):
        raise CertsymError(f"{where}: float {obj!r} in a claim section (claims must be exact strings)")
    if isinstance(obj, dict):
        for k, v in obj.items():
            validate_exact(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            validate_exact(v, f"{where}[{i}]")


def atomic_write_text(path, text: str) -> None:
    """Write via a temporary file in the same folder and rename: never a half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def dump(cert: dict) -> str:
    for section in ("barrier", "weights"):
        if section in cert:
            validate_exact(cert[section], section)
    return json.dumps(cert, indent=1, sort_keys=False) + "\n"


def write(cert: dict, path) -> None:
    atomic_write_text(path, dump(cert))


def parse_file(path, kind: str, parse, errors: tuple, bad: str):
    """(Path, parse(text)) of a UTF-8 file, or CertsymError: "no such {kind} file", or
    "{bad} (why)" when decoding or parse raises one of `errors`."""
    path = Path(path)
    if not path.is_file():
        raise CertsymError(f"{path}: no such {kind} file")
    try:
        return path, parse(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, *errors) as exc:
        raise CertsymError(f"{path}: {bad} ({exc})") from None


def read(path) -> dict:
    path, cert = parse_file(path, "certificate", json.loads, (json.JSONDecodeError,), "not a JSON certificate")
    if not isinstance(cert, dict) or cert.get("format") != FORMAT:
        raise CertsymError(f"{path}: not a certsym certificate (format field missing)")
    if cert.get("schema_version") not in (1, SCHEMA_VERSION):
        raise CertsymError(f"{path}: schema version {cert.get('schema_version')!r}, "
                           f"this certsym reads 1 and {SCHEMA_VERSION}")
    return cert
