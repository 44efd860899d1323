"""Snapshots of what the daemon learned, so that a restart (or a kill -9) forgets nothing.

Theory of operation
-------------------
A snapshot holds the mapper's learned state and the goal that was being pursued:

* the mapper's hit counts (sparse: flat cell indices and counts, in the mapper's exact 1e-4
  units) and its static flags; objects and the ageing list follow from those and the config;
* the grid geometry they belong to, as the growth (bottom, left, top, right) in cells of the
  prior map plus the resulting width and height; on restore the planner grows by exactly that
  first, so every index means the same cell it meant before;
* a fingerprint of the prior map (cells, resolution, origin): a snapshot learned on another map
  file or at another resolution must not be laid over this one, and is refused;
* the active goal, if any, so the restarted daemon can give it its result (``aborted``);
* whether the e-stop was engaged: a restarted daemon comes up engaged until someone releases it;
* the wall time of the save and the scan period seen, for ageing on restore.

File format: ``MAGIC`` (8 bytes), format version (u32), CRC-32 of the body (u32), body length
(u64), then the body: one msgpack map (msgspec's ``Snapshot`` below). Every way a file can be
wrong (not ours, another format version, truncated, bit rot, a schema mismatch, indices off the
grid) raises :class:`PersistError` with one clear sentence; callers log it and start empty.

Writes are atomic: the bytes go to a temporary file in the same folder, are fsync'ed, and
replace the old file with ``os.replace`` (then the folder is fsync'ed so the rename itself
survives a power cut). A reader therefore sees the old snapshot or the new one, never half.

Pure: no clock (the caller passes wall times in), no asyncio; plain file I/O only.
"""

from __future__ import annotations

import hashlib
import math
import os
import struct
import tempfile
import zlib
from pathlib import Path

import msgspec
import numpy as np
from navd import files
from navd.errors import NavdValueError

__all__ = ["PersistError", "GoalRecord", "Snapshot", "MAGIC", "FORMAT_VERSION", "FILE_NAME", "encode", "decode",
           "fingerprint", "growth_from_prior", "write_atomic", "read", "scans_away", "pack", "ABORT_REASON"]

MAGIC = b"NAVDSTAT"
FORMAT_VERSION = 1
FILE_NAME = "learned_map.navdstate"
ABORT_REASON = "the daemon restarted"     # the result reason of a goal the last run died on
_HEADER = struct.Struct("<8sIIQ")
_MAX_BODY = 1 << 31              # far above 4 M cells x 12 bytes; a length beyond is corruption


class PersistError(NavdValueError):
    """A snapshot that cannot be used (and why, in one sentence)."""


class GoalRecord(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    goal_id: str
    x: float
    y: float
    theta: float | None = None
    tolerance: float | None = None
    state: str = ""                   # the navigator's state when saved (for the log)
    stamp: float = 0.0                # message time the goal arrived


class Snapshot(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    saved_at: float                   # wall time of the save (s since the epoch)
    prior: str                        # fingerprint() of the prior map
    prior_source: str = ""            # the prior map's file, for messages
    resolution: float
    prior_width: int
    prior_height: int
    grow: tuple[int, int, int, int] = (0, 0, 0, 0)   # cells added (bottom, left, top, right) to the prior
    width: int
    height: int
    cells: bytes = b""                # int32 LE flat indices [iy * width + ix] of cells with a count
    counts: bytes = b""               # int32 LE counts of those cells (1e-4 units, mapper.SCALE)
    static: bytes = b""               # int32 LE flat indices of static cells
    scans: int = 0                    # scans the mapper had folded in
    scan_period: float | None = None  # seconds between scans as seen (for ageing on restore)
    goal: GoalRecord | None = None
    estop: bool = False               # the e-stop was engaged: a restarted daemon comes up engaged

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c, q, st = (np.frombuffer(b, dtype="<i4").astype(np.int32) for b in (self.cells, self.counts, self.static))
        return c, q, st


def pack(a: np.ndarray) -> bytes:
    return np.ascontiguousarray(a, dtype="<i4").tobytes()


def fingerprint(data: np.ndarray, resolution: float, origin: tuple[float, float]) -> str:
    """Identity of a prior map: its cell values, shape, resolution and origin."""
    d = np.ascontiguousarray(data, dtype=np.int8)
    h = hashlib.sha256()
    h.update(struct.pack("<qqddd", d.shape[0], d.shape[1], float(resolution), float(origin[0]), float(origin[1])))
    h.update(d.tobytes())
    return h.hexdigest()


def encode(snap: Snapshot) -> bytes:
    body = msgspec.msgpack.encode(snap)
    return _HEADER.pack(MAGIC, FORMAT_VERSION, zlib.crc32(body), len(body)) + body


def decode(data: bytes) -> Snapshot:
    """Bytes of a snapshot file -> a checked Snapshot, or PersistError saying what is wrong."""
    if len(data) < _HEADER.size:
        raise PersistError(f"truncated: {len(data)} bytes, shorter than the {_HEADER.size}-byte header")
    magic, version, crc, length = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PersistError("not a navd state file (wrong magic bytes)")
    if version != FORMAT_VERSION:
        raise PersistError(f"format version {version}, this navd reads version {FORMAT_VERSION}")
    body = data[_HEADER.size:]
    if length > _MAX_BODY or len(body) != length:
        raise PersistError(f"truncated or padded: body of {len(body)} bytes, header says {length}")
    if zlib.crc32(body) != crc:
        raise PersistError("corrupt: checksum mismatch")
    try:
        snap = msgspec.msgpack.decode(body, type=Snapshot)
    except msgspec.DecodeError as exc:
        raise PersistError(f"corrupt: {exc}") from None
    _check(snap)
    return snap


def _check(s: Snapshot) -> None:
    if not (math.isfinite(s.resolution) and s.resolution > 0):
        raise PersistError(f"bad resolution {s.resolution!r}")
    if not math.isfinite(s.saved_at):
        raise PersistError(f"bad save time {s.saved_at!r}")
    if s.scan_period is not None and not (math.isfinite(s.scan_period) and s.scan_period > 0):
        raise PersistError(f"bad scan period {s.scan_period!r}")
    if min(s.prior_width, s.prior_height) < 1 or min(s.grow) < 0:
        raise PersistError(f"bad geometry: prior {s.prior_width}x{s.prior_height}, growth {s.grow}")
    b, l, t, r = s.grow
    if (s.width, s.height) != (s.prior_width + l + r, s.prior_height + b + t):
        raise PersistError(f"bad geometry: {s.width}x{s.height} is not the prior "
                           f"{s.prior_width}x{s.prior_height} grown by {s.grow}")
    for name in ("cells", "counts", "static"):
        if len(getattr(s, name)) % 4:
            raise PersistError(f"corrupt: {name} is not a whole number of int32")
    cells, counts, static = s.arrays()
    if len(cells) != len(counts):
        raise PersistError(f"corrupt: {len(cells)} cells but {len(counts)} counts")
    n = s.width * s.height
    for name, a in (("cell", cells), ("static cell", static)):
        if len(a) and not (0 <= int(a.min()) and int(a.max()) < n):
            raise PersistError(f"corrupt: a {name} index lies off the {s.width}x{s.height} grid")
    if len(counts) and int(counts.min()) < 0:
        raise PersistError("corrupt: a negative count")
    g = s.goal
    if g is not None and not all(math.isfinite(v) for v in (g.x, g.y, g.stamp, g.theta or 0.0, g.tolerance or 0.0)):
        raise PersistError("corrupt: the goal record is not finite")


def growth_from_prior(snap: Snapshot, prior_fingerprint: str, prior_shape: tuple[int, int],
                      prior_source: str = "") -> tuple[int, int, int, int]:
    """The growth to apply to this prior map before the snapshot's cells fit; PersistError when the
    snapshot was learned on another prior map."""
    if snap.prior != prior_fingerprint or (snap.prior_height, snap.prior_width) != tuple(prior_shape):
        was = f" ({snap.prior_source})" if snap.prior_source else ""
        now = f" ({prior_source})" if prior_source else ""
        raise PersistError(f"learned on another prior map{was} at {snap.resolution:g} m/cell, "
                           f"not this one{now}")
    return snap.grow


def scans_away(snap: Snapshot, now: float, default_period: float = 0.1) -> int:
    """Scans that would have passed between the save and `now` (wall seconds) at the scan period
    seen before; 0 for a clock that went back."""
    away = now - snap.saved_at
    if not math.isfinite(away) or away <= 0:
        return 0
    period = snap.scan_period or default_period
    return int(min(away / period, 2**31 - 1))


def write_atomic(path: str | Path, data: bytes) -> None:
    """Replace `path` by `data` so that a crash at any moment leaves the old file or the new one."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dfd)
    except OSError:
        pass
    finally:
        os.close(dfd)


def read(path: str | Path) -> Snapshot | None:
    """The snapshot at `path`; None when there is none; PersistError when it cannot be used."""
    try:
        data = files.read_bytes(path, _HEADER.size + _MAX_BODY)
    except files.FileReadError as exc:
        if exc.missing:
            return None
        raise PersistError(f"cannot read ({exc})") from None
    return decode(data)
