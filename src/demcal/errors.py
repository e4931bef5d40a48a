"""The one exception type for errors a user can cause, its warning, and file guards.

Every message names the offending field (config key, CSV column, file, parameter)
and says how to fix it. The CLI prints the message, not a traceback, and exits 2.

A result that is legal but suspicious is a :class:`DemcalWarning` (``warnings.warn``):
the CLI prints it as one ``warning:`` line on stderr and still exits 0.

The guards below turn the usual ways a path can be wrong (missing, a directory, not
readable, binary where text is expected, a folder that cannot be written) into one
DemcalError naming the option, *before* any work is done:

- :func:`read_text` reads a user's text file (CSV, TOML);
- :func:`check_input_file` checks a path that a library will open itself;
- :func:`prepare_output_file` / :func:`prepare_output_dir` create the folder and probe
  that it can be written, so an unwritable ``--out`` fails before a simulation, not after.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from pathlib import Path


# Largest text input (CSV, TOML) read whole: readings and configs are kilobytes to megabytes.
MAX_TEXT_BYTES = 256 * 2**20


class DemcalError(Exception):
    """A user-fixable problem: bad config, file, column, parameter or time step."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(f"{field}: {message}" if field else message)


class DemcalWarning(UserWarning):
    """A legal but suspicious input or result (printed as one ``warning:`` line by the CLI)."""


def warn(message: str, *, field: str | None = None, stacklevel: int = 2) -> None:
    """Issue a DemcalWarning (``field: message``)."""
    warnings.warn(f"{field}: {message}" if field else message, DemcalWarning, stacklevel=stacklevel + 1)


def one_line(text: object) -> str:
    """``text`` on one line: newlines and other control characters become spaces."""
    return " ".join("".join(c if c.isprintable() else " " for c in str(text)).split())


def check_input_file(path: str | Path, *, field: str, what: str = "file") -> Path:
    """``path`` as a Path if it is an existing, readable regular file; else a DemcalError."""
    p = Path(path)
    if p.is_dir():
        raise DemcalError(f"{p} is a directory; give the path of the {what} itself", field=field)
    if not p.exists():
        raise DemcalError(f"no such file: {p}; check the path of the {what}", field=field)
    if not p.is_file():
        raise DemcalError(f"{p} is not a regular file; give the path of the {what}", field=field)
    if not os.access(p, os.R_OK):
        raise DemcalError(f"cannot read {p} (permission denied); check its permissions", field=field)
    return p


def read_text(path: str | Path, *, field: str, what: str = "text file", encoding: str = "utf-8") -> str:
    """The text of a user's file, or one DemcalError (missing, directory, unreadable, binary)."""
    p = check_input_file(path, field=field, what=what)
    size = p.stat().st_size
    if size > MAX_TEXT_BYTES:
        raise DemcalError(f"{p} is {size / 2**20:.0f} MiB; a {what} is far smaller (at most "
                          f"{MAX_TEXT_BYTES / 2**20:.0f} MiB here): is it the right file?", field=field)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise DemcalError(f"cannot read {p} ({one_line(exc.strerror or exc)})", field=field) from None
    if b"\x00" in data[:8192]:
        raise DemcalError(f"{p} is a binary file; give the {what} (text) itself", field=field)
    try:
        return data.decode("utf-8-sig" if encoding == "utf-8" else encoding)
    except UnicodeDecodeError as exc:
        raise DemcalError(f"{p} is not UTF-8 text (byte {exc.start} is 0x{data[exc.start]:02x}); it is a binary "
                          f"file or another encoding: give the {what} saved as UTF-8 text", field=field) from None


def _probe_directory(directory: Path, field: str) -> None:
    """Create ``directory`` (and parents) and write/remove a probe file in it."""
    for parent in (directory, *directory.parents):
        if parent.exists():
            if not parent.is_dir():
                raise DemcalError(f"{parent} is a file, so the folder {directory} cannot be made; "
                                  "choose another path", field=field)
            break
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".demcal-probe-", dir=directory)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise DemcalError(f"cannot write into {directory} ({one_line(exc.strerror or exc)}); choose a folder "
                          "you can write to", field=field) from None


def prepare_output_dir(path: str | Path, *, field: str) -> Path:
    """Create the output folder ``path`` and check it can be written (before any work)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise DemcalError(f"{p} is a file; give a folder for the outputs", field=field)
    _probe_directory(p, field)
    return p


def prepare_output_file(path: str | Path, *, field: str, suffixes: tuple[str, ...] = ()) -> Path:
    """Check that the output file ``path`` can be written (its folder is created) before any work.

    Nothing is written at ``path`` itself; an existing file there must be writable.
    """
    p = Path(path)
    if p.is_dir():
        example = p / ("out" + (suffixes[0] if suffixes else ""))
        raise DemcalError(f"{p} is a directory; give a file name for the output (e.g. {example})", field=field)
    if suffixes and p.suffix.lower() not in suffixes:
        raise DemcalError(f"'{p.name}' should end in {' or '.join(suffixes)}", field=field)
    if p.exists() and not os.access(p, os.W_OK):
        raise DemcalError(f"cannot overwrite {p} (permission denied); choose another file", field=field)
    _probe_directory(p.parent if str(p.parent) else Path("."), field)
    return p


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_atomic(path: str | Path, data: str | bytes) -> Path:
    """Write ``data`` to ``path`` through a temporary file in the same folder (no partial file)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        # mkstemp makes the file 0600: give it the mode an ordinary write would (the old file's, or 0666 - umask)
        os.fchmod(fd, p.stat().st_mode & 0o7777 if p.exists() else 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as handle:
            handle.write(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, p)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return p


def strict_json(data, *, indent: int | None = 2) -> str:
    """JSON text in which a NaN or infinite float is ``null`` (``NaN`` is not JSON; parsers reject it)."""
    import json
    import math

    def clean(value):
        if isinstance(value, float):
            return value if math.isfinite(value) else None
        if isinstance(value, dict):
            return {k: clean(v) for k, v in value.items()}
        if isinstance(value, (list, tuple)):
            return [clean(v) for v in value]
        return value

    return json.dumps(clean(data), indent=indent, allow_nan=False)


def closest(key: str, names: list[str] | tuple[str, ...], n: int = 2, cutoff: float = 0.6) -> list[str]:
    """The names nearest a misspelt ``key`` (difflib's ratio, best first)."""
    import difflib

    return difflib.get_close_matches(key, list(names), n=n, cutoff=cutoff)


def did_you_mean(key: str, names: list[str] | tuple[str, ...], n: int = 2, cutoff: float = 0.6) -> str:
    """' (did you mean X or Y?)' for the names nearest a misspelt ``key``, else ''."""
    close = closest(key, names, n=n, cutoff=cutoff)
    return f" (did you mean {' or '.join(close)}?)" if close else ""


def unknown_name(what: str, key: str, valid: list[str] | tuple[str, ...]) -> str:
    """'unknown WHAT KEY (did you mean ...?)' with the names it could be: those of KEY's own section
    (rig.*), or the sections and plain names when the section itself is unknown -- not the whole list."""
    names = list(dict.fromkeys(valid))
    section = key.split(".")[0] + "." if "." in key else ""
    same = [n for n in names if section and n.startswith(section)]
    if same:
        choices = f"names under {section}: {', '.join(same)}"
    else:
        plain = [n for n in names if "." not in n]
        sections = sorted({n.split(".")[0] + "." for n in names if "." in n})
        choices = "valid names: " + ", ".join(plain + [f"{s}*" for s in sections])
    return f"unknown {what} {key!r}{did_you_mean(key, names, n=3)}; {choices}"


def refield(exc: DemcalError, fields: dict[str, str], default: str) -> DemcalError:
    """The same error under the caller's name for its field: a library function names its own
    argument (sphere_radius), a config or CLI calls it otherwise (particles.sphere_radius_mm)."""
    message = str(exc).removeprefix(f"{exc.field}: ") if exc.field else str(exc)
    return DemcalError(message, field=fields.get(exc.field or "", default))
