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
from certsym.io.controller import file_sha256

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


def umask() -> int:
    """The process's umask (read by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str) -> None:
    """Write via a temporary file in the same folder and rename: never a half-written file.
    The file gets the mode a plain open() would give it (0666 less the umask: usually 0644;
    mkstemp alone creates 0600)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path, data: bytes) -> None:
    """atomic_write_text for bytes."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fchmod(fh.fileno(), 0o666 & ~umask())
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
    """The certificate (or refutation) as JSON at path, atomically; meta.system_file, an
    absolute path in memory, is written relative to the file's own folder."""
    atomic_write_text(path, dump(relative_system_file(cert, path)))


def relative_system_file(doc: dict, path) -> dict:
    """doc with meta.system_file relative to the folder of path (when it is absolute), and
    meta.system_file_base = "certificate" saying so."""
    meta = doc.get("meta")
    name = meta.get("system_file") if isinstance(meta, dict) else None
    if not name or not Path(name).is_absolute():
        return doc
    rel = os.path.relpath(name, Path(path).resolve().parent)
    return {**doc, "meta": {**meta, "system_file": rel, "system_file_base": "certificate"}}


def resolve_system_file(doc: dict, doc_path=None) -> Path | None:
    """The system file a certificate or refutation names (meta.system_file): relative to the
    file's own folder (certificates since issue 9 say so in meta.system_file_base), else to one
    of the folders above it or to the working directory (older certificates named it relative
    to the project root); of the candidates that exist, the one whose sha256 is the recorded
    one. None if none exists."""
    meta = doc.get("meta") if isinstance(doc.get("meta"), dict) else {}
    name = meta.get("system_file")
    if not isinstance(name, str) or not name:
        return None
    p = Path(name)
    if p.is_absolute():
        candidates = [p]
    else:
        bases = []
        if doc_path is not None:
            here = Path(doc_path).resolve().parent
            bases += [here, *here.parents]
        candidates = [b / p for b in bases + [Path.cwd()]]
    found = [c for c in candidates if c.is_file()]
    system = doc.get("barrier", {}).get("system", doc.get("system", {})) if isinstance(doc, dict) else {}
    want = system.get("sha256", {}).get("system") if isinstance(system, dict) else None
    for c in found:
        if file_sha256(c) == want:
            return c.resolve()
    return found[0].resolve() if found else None


def project_path(path) -> str:
    """A path as printed in documents: relative to the working directory when inside it (the
    project), else the file name alone (never an absolute local path)."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return p.name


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
