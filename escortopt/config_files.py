"""Reading a config file: its text, safely, and its TOML tables.

:func:`read_config_text` reads a regular file of at most :data:`MAX_CONFIG_BYTES` as UTF-8
text (a FIFO or a device is refused before it is read); :func:`read_toml` parses it.  Each
failure is a one-line :class:`~escortopt.config_errors.ConfigError` naming the file.  What
the tables hold is checked by :func:`escortopt.params.load_config`, which reads them.
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import Any

from .config_errors import ConfigError

MAX_CONFIG_BYTES = 16 * 2**20
"""The largest config file read, bytes (16 MiB): four times the largest a valid config
needs (``escortopt config`` writes 3.9 MiB for the 100,000 objects scenario.objects may
list, at full precision), and a bound on what a file that is not a config can cost."""

_FILE_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def file_kind(mode: int) -> str:
    """What a file that is not a regular one is ('a FIFO', 'a character device', ...), from its st_mode."""
    return next((kind for test, kind in _FILE_KINDS if test(mode)), "not a regular file")


def read_config_text(path: str | Path) -> str:
    """The text of a config file, or a one-line :class:`ConfigError` naming the file: it is
    missing, a directory, not a regular file (a FIFO, /dev/zero: it would block or never
    end), larger than :data:`MAX_CONFIG_BYTES`, unreadable or not UTF-8 text.

    The file is opened non-blocking (a FIFO's open returns at once instead of waiting for a
    writer) and checked with ``fstat`` on the open file, so it cannot be swapped for another
    between the check and the read; at most ``MAX_CONFIG_BYTES + 1`` bytes are read."""
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise ConfigError(f"config file {str(p)!r} does not exist") from None
    except IsADirectoryError:  # pragma: no cover - Linux opens a directory read-only; fstat tells below
        raise ConfigError(f"config file {str(p)!r} is a directory, not a file") from None
    except (OSError, ValueError) as exc:  # permission denied, an I/O error, a NUL in the name
        raise ConfigError(f"config file {str(p)!r} cannot be read ({getattr(exc, 'strerror', None) or exc})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ConfigError(f"config file {str(p)!r} is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise ConfigError(f"config file {str(p)!r} is not a regular file ({file_kind(st.st_mode)})")
        if st.st_size > MAX_CONFIG_BYTES:
            raise ConfigError(f"config file {str(p)!r} is larger than {MAX_CONFIG_BYTES // 2**20} MiB "
                              f"({st.st_size} bytes)")
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as fh:
            data = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:  # an I/O error while reading
        raise ConfigError(f"config file {str(p)!r} cannot be read ({exc.strerror or exc})") from None
    finally:
        os.close(fd)
    if len(data) > MAX_CONFIG_BYTES:  # it grew after the check
        raise ConfigError(f"config file {str(p)!r} is larger than {MAX_CONFIG_BYTES // 2**20} MiB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                          f"{exc.start})") from None


def read_toml(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML config file (:func:`read_config_text`), or a one-line
    :class:`ConfigError` naming the file: it is not valid TOML, or nests too deeply."""
    p = Path(path)
    try:
        return tomllib.loads(read_config_text(p))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: {exc}") from None
    except RecursionError:  # tomllib parses nested arrays and inline tables recursively
        raise ConfigError(f"config file {str(p)!r} is not valid TOML: nested too deeply for the parser "
                          f"(a config's lists and tables nest a few levels deep)") from None
