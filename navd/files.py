"""Bounded reads of the files navd is pointed at: the config, the users and password files, a
map's YAML, image or Moving AI text, a batch of plan queries, the TLS files' size.

Theory of operation
-------------------
Every such path comes from someone else (a config key, a command-line argument), so it may name
anything: a directory, ``/dev/zero`` (endless), a FIFO nobody writes (a read that never
returns), or a regular file far larger than any config or map. :func:`open_regular` opens the
path once (non-blocking, so a FIFO cannot hang the open), checks *the opened file* with
``fstat`` (no gap between the check and the read for the path to change in) and refuses
anything but a regular file within the caller's size cap; :func:`read_bytes` then reads at most
one byte past the cap (a file that grew after the check, or a kernel file that reports size 0,
is still bounded). :func:`read_text` decodes, and a file that is not in the encoding is refused
too.

The caps: :data:`MAX_TEXT_BYTES` (1 MiB) for configs, users files, map YAMLs and password
files, far beyond any real one; callers reading bulk data (a map image, a Moving AI map, plan
queries) pass their own cap, derived from what they accept anyway.

Every refusal is a :class:`FileReadError` whose message says why without the path: the caller
names the file and the key or argument it came from, in the one line its command prints.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import BinaryIO

from navd.errors import NavdValueError

MAX_TEXT_BYTES = 1 << 20  # a config, a users file, a map YAML, a password file


class FileReadError(NavdValueError):
    """A file that cannot be read as asked (the message says why, not which file); ``missing``:
    there is nothing at the path."""

    def __init__(self, message: str, missing: bool = False) -> None:
        super().__init__(message)
        self.missing = missing


def size_text(n: int) -> str:
    """A byte count for a message: 1 MiB, 400 MiB, 512 bytes."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            v = n / scale
            return f"{v:.0f} {unit}" if v == int(v) else f"{v:.1f} {unit}"
    return f"{n} bytes"


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a named pipe"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def open_regular(path: str | Path, max_bytes: int) -> BinaryIO:
    """``path`` opened for binary reading, if it is a regular file of at most ``max_bytes``;
    else :class:`FileReadError` ("No such file or directory", "a directory, not a regular
    file", "3000000 bytes, more than the 1 MiB allowed")."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except OSError as exc:
        raise FileReadError(exc.strerror or str(exc), isinstance(exc, FileNotFoundError)) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            kind = _kind(st.st_mode)
            raise FileReadError(kind if kind.startswith("not ") else f"{kind}, not a regular file")
        if st.st_size > max_bytes:
            raise FileReadError(f"{st.st_size} bytes, more than the {size_text(max_bytes)} allowed")
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def check_regular(path: str | Path, max_bytes: int) -> None:
    """Raise :class:`FileReadError` unless ``path`` is a regular file of at most ``max_bytes``
    (for files another library reads: the TLS certificates and keys)."""
    open_regular(path, max_bytes).close()


def read_bytes(path: str | Path, max_bytes: int = MAX_TEXT_BYTES) -> bytes:
    """The contents of the regular file ``path``, at most ``max_bytes`` of them."""
    with open_regular(path, max_bytes) as f:
        try:
            data = f.read(max_bytes + 1)
        except OSError as exc:
            raise FileReadError(exc.strerror or str(exc)) from None
    if len(data) > max_bytes:
        raise FileReadError(f"more than the {size_text(max_bytes)} allowed")
    return data


def read_text(path: str | Path, max_bytes: int = MAX_TEXT_BYTES, encoding: str = "utf-8") -> str:
    """The contents of the regular file ``path`` as text (at most ``max_bytes`` bytes of it)."""
    data = read_bytes(path, max_bytes)
    try:
        return data.decode(encoding)
    except UnicodeDecodeError as exc:
        name = "UTF-8" if encoding.replace("-", "").lower() == "utf8" else encoding.upper()
        raise FileReadError(f"not {name} text: byte 0x{data[exc.start]:02x} at offset "
                            f"{exc.start}") from None
