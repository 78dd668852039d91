"""The run log: one row per control cycle, written so that an interrupted run keeps it.

Layout of a run folder while a run is under way:

* ``log_schema.json`` -- column names, widths and units, written first;
* ``log.bin`` -- float64 rows appended in chunks and flushed (a killed process leaves
  every complete chunk readable).

A row is filled in place and counts once :meth:`RunLogWriter.commit` is called: a cycle cut
short (Ctrl-C between its first and its last column) leaves no half-written row behind.

When the run ends (normally, by an error or by Ctrl-C) the writer converts them into
``log.npz`` (one array per column, ``t`` first) and deletes ``log.bin``.
:func:`load_log` reads either form.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["RUN_FILES", "LogColumns", "RunLogWriter", "holds_run", "load_log", "unused_run_folder"]

#: the files a run leaves in its folder: a folder holding one of them holds a run
RUN_FILES = ("metrics.json", "run.json", "log.npz", "log.bin", "log_schema.json")

LogColumns = Mapping[str, tuple[int, str]]  # name -> (width, unit)


class RunLogWriter:
    """Append-only writer of per-cycle rows."""

    def __init__(
        self, folder: str | Path, columns: LogColumns, *, chunk_rows: int = 1000, meta: dict[str, Any] | None = None
    ) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.columns = {k: (int(w), u) for k, (w, u) in columns.items()}
        self.offsets: dict[str, slice] = {}
        c = 0
        for k, (w, _) in self.columns.items():
            self.offsets[k] = slice(c, c + w)
            c += w
        self.width = c
        self.chunk = np.full((chunk_rows, self.width), np.nan)
        self.n_in_chunk = 0
        self.rows = 0
        self._pending = False  # a row handed out by row() and not committed yet
        self._written = 0  # rows of the chunk already on disk
        self.bin_path = self.folder / "log.bin"
        self.npz_path = self.folder / "log.npz"
        schema = {
            "columns": [{"name": k, "width": w, "unit": u} for k, (w, u) in self.columns.items()],
            "dtype": "float64",
            "meta": meta or {},
        }
        (self.folder / "log_schema.json").write_text(json.dumps(schema, indent=1))
        for p in (self.bin_path, self.npz_path):
            if p.exists():
                p.unlink()
        self._fh = open(self.bin_path, "ab")  # noqa: SIM115 - closed in close()
        self.closed = False

    def row(self) -> np.ndarray:
        """The next row to fill (a view; NaN-initialised). It is written by the next
        :meth:`flush` only once :meth:`commit` has been called; a second ``row()`` without
        a commit hands out the same row again, cleared."""
        if self._pending:
            r = self.chunk[self.n_in_chunk]
            r.fill(np.nan)
            return r
        if self.n_in_chunk == self.chunk.shape[0]:
            self.flush()
        self._pending = True
        return self.chunk[self.n_in_chunk]

    def commit(self) -> None:
        """The row from :meth:`row` is complete: it belongs to the log."""
        if not self._pending:
            raise InputError("RunLogWriter.commit() without a row: call row() first")
        self._pending = False
        self.n_in_chunk += 1
        self.rows += 1

    def set(self, row: np.ndarray, name: str, value: Any) -> None:
        row[self.offsets[name]] = value

    def flush(self) -> None:
        """Write the committed rows not on disk yet. A row being filled stays where it is (the
        caller holds a view of it): the chunk is recycled at the next flush without one."""
        if self.n_in_chunk > self._written:
            self._fh.write(self.chunk[self._written : self.n_in_chunk].tobytes())
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._written = self.n_in_chunk
        if not self._pending and self.n_in_chunk:
            self.chunk[: self.n_in_chunk].fill(np.nan)
            self.n_in_chunk = self._written = 0

    def close(self) -> Path:
        """Flush the committed rows (a row never committed is dropped), write ``log.npz``
        and remove ``log.bin``. Safe to call twice."""
        if self.closed:
            return self.npz_path
        if self._pending:
            self.chunk[self.n_in_chunk].fill(np.nan)
            self._pending = False
        self.flush()
        self._fh.close()
        data = _read_bin(self.bin_path, self.columns)
        tmp = self.folder / "log.tmp.npz"
        np.savez_compressed(tmp, **data)  # type: ignore[arg-type]  # numpy's stub types the first kwarg
        os.replace(tmp, self.npz_path)
        self.bin_path.unlink()
        self.closed = True
        return self.npz_path


def _read_bin(path: Path, columns: Mapping[str, tuple[int, str]]) -> dict[str, np.ndarray]:
    width = sum(w for w, _ in columns.values())
    raw = np.fromfile(path, dtype=np.float64)
    n = raw.size // width
    table = raw[: n * width].reshape(n, width)
    out = {}
    c = 0
    for k, (w, _) in columns.items():
        out[k] = table[:, c] if w == 1 else table[:, c : c + w]
        c += w
    return out


def load_log(folder: str | Path) -> dict[str, np.ndarray]:
    """Read a run folder's log (``log.npz``, or ``log.bin`` left by a killed run)."""
    folder = Path(folder)
    npz = folder / "log.npz"
    if npz.exists():
        with np.load(npz) as z:
            return {k: z[k] for k in z.files}
    schema_path = folder / "log_schema.json"
    if not schema_path.exists():
        raise InputError(f"{folder} holds no run log (no log.npz, no log_schema.json)")
    schema = json.loads(schema_path.read_text())
    cols = {c["name"]: (int(c["width"]), c["unit"]) for c in schema["columns"]}
    return _read_bin(folder / "log.bin", cols)


def holds_run(folder: str | Path) -> bool:
    """Whether ``folder`` holds a run (one of :data:`RUN_FILES`)."""
    folder = Path(folder)
    return any((folder / name).exists() for name in RUN_FILES)


def unused_run_folder(folder: str | Path) -> Path:
    """``folder`` if it holds no run, else the first of ``folder-2``, ``folder-3``... that
    holds none: a run never overwrites another one."""
    folder = Path(folder)
    if not folder.name:  # "." or a root: number the folder by its own name
        folder = folder.resolve()
    k = 1
    candidate = folder
    while holds_run(candidate):
        k += 1
        candidate = folder.with_name(f"{folder.name}-{k}")
    return candidate
