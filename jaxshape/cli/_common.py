"""What ``design crane`` and ``design mirror`` share: the ``--params FILE`` reader and the
checks of option values that run before any computation (a bad value is a ValueError
naming the option; the ``jaxshape`` command prints it as one line, status 2)."""

import json
import math
import tempfile
from pathlib import Path


def read_params_file(path, *, system: str, fields, options_table: str, option_keys):
    """Parameter fields and an optional table of command options from TOML (``.toml``)
    or JSON.

    The fields of ``system`` ("crane": `CraneParams`, "mirror": `MirrorParams`; SI units)
    stand at the top level or in a ``[system]`` table; ``[options_table]`` holds command
    options (keys ``option_keys``). Returns ``(fields as floats, options dict)``; an
    unreadable file, an unknown field or key, or a field that is not a number is a
    ValueError naming ``--params`` and the file.
    """
    import tomllib

    p = Path(path)
    kind = "TOML" if p.suffix.lower() == ".toml" else "JSON"
    where = f"--params {str(p)!r}"
    try:
        raw = p.read_bytes()
        doc = tomllib.loads(raw.decode()) if kind == "TOML" else json.loads(raw)
    except (OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        raise ValueError(f"{where}: cannot read it as {kind}: "
                         f"{' '.join(str(exc).split())}") from None
    label = f"{system.capitalize()}Params"
    if not isinstance(doc, dict):
        raise ValueError(f"{where}: expected a table of {label} fields")
    doc = dict(doc)
    options = doc.pop(options_table, {}) or {}
    table = doc.pop(system, None) or {}
    if not isinstance(table, dict):
        raise ValueError(f"{where}: [{system}] must be a table of {label} fields")
    if not isinstance(options, dict):
        raise ValueError(f"{where}: [{options_table}] must be a table")
    vals = dict(table) | doc
    fields = list(fields)
    bad = sorted(set(vals) - set(fields))
    if bad:
        raise ValueError(f"{where}: unknown {system} field(s) {bad}; valid: {sorted(fields)} "
                         f"and a [{options_table}] table")
    bad = sorted(set(options) - set(option_keys))
    if bad:
        raise ValueError(f"{where}: unknown [{options_table}] key(s) {bad}; valid: "
                         f"{list(option_keys)}")
    for k, v in vals.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ValueError(f"{where}: {k} = {v!r} must be a number (SI)")
    return {k: float(v) for k, v in vals.items()}, options


def integer_option(flag: str, value, lo: int, hi: int):
    """``value`` (None passes) an integer in [lo, hi], else a ValueError naming ``flag``."""
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{flag} {value!r}: must be an integer in [{lo}, {hi}]")
    return value


def number_option(flag: str, value, *, lo: float = -math.inf, lo_open: bool = False):
    """``value`` (None passes) a finite number >= lo (> lo with ``lo_open``)."""
    if value is None:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not math.isfinite(v) or v < lo or (lo_open and v == lo):
        bound = "" if lo == -math.inf else f" {'>' if lo_open else '>='} {lo:g}"
        raise ValueError(f"{flag} {value!r}: must be a finite number{bound}")
    return v


def writable_folder(flag: str, folder) -> Path:
    """Make ``folder`` and check that a file can be written in it (before the work, not
    after); a ValueError naming ``flag`` otherwise."""
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".jaxshape-write-test-"):
            pass
    except OSError as exc:
        raise ValueError(f"{flag} {str(folder)!r}: cannot write there "
                         f"({exc.strerror or type(exc).__name__})") from None
    return folder


def writable_file(flag: str, path) -> Path:
    """``path`` can be written as a file: not an existing folder, its folder writable."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{flag} {str(path)!r}: is a folder (a file name is expected)")
    writable_folder(flag, path.parent)
    return path
