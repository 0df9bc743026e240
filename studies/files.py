"""Checks of the files a user names, made before any work starts.

Each failed check is a one-line :class:`ConfigError` that names the file (the command
line prints it as ``error: ...`` with exit status 2).  The config file itself is checked
where it is read, by :func:`escortopt.params.load_config`.

* :func:`check_output_dir` -- an output directory is created and a file written in it.
* :func:`check_output_file` -- an output file is not a directory and its directory works.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from escortopt.params import ConfigError


def _reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc)


def check_output_dir(path: str | Path, what: str = "output directory") -> Path:
    """Create the directory (and its parents) and write a file in it; a ConfigError if not."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{what} {str(p)!r} is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"{what} {str(p)!r} cannot be created ({_reason(exc)})") from None
    try:
        with tempfile.NamedTemporaryFile(dir=p, prefix=".escortopt-write-test-") as fh:
            fh.write(b"x")
            fh.flush()
    except OSError as exc:
        raise ConfigError(f"{what} {str(p)!r} cannot be written ({_reason(exc)})") from None
    return p


def check_output_file(path: str | Path) -> Path:
    """An output file: not a directory, and its directory can be created and written."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"output file {str(p)!r} is a directory")
    check_output_dir(p.parent, what=f"output file {str(p)!r}: directory")
    return p
