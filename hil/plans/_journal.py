"""A sweep's results folder (`hil sweep --out DIR`, docs/sweeps.md): DIR/journal.jsonl, one JSON
row per controller run per point, appended and fsync'ed as each point arrives, and
DIR/results.parquet, the same rows flattened (pyarrow), rewritten from the journal at the end.

Each line is written with one write() of the whole line and its newline, so a crash or a kill
leaves at most a torn last line: reading skips it, and opening the journal to append cuts it off
first, so a resumed sweep never writes after half a line. The Parquet file is written beside and
renamed over the old one, so it is always a whole file.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from hil.errors import SweepError

__all__ = ["JOURNAL", "PARQUET", "ROW_FIELDS", "Journal", "compact", "flatten_row", "read_journal"]

JOURNAL = "journal.jsonl"
PARQUET = "results.parquet"
# a row's fields (the schema agreed with `hil sweep-report`), nested ones flattened with a prefix
ROW_FIELDS = ("key", "point", "seed", "plan", "controller", "verdict", "reproduce", "wall_time_s", "attempt",
              "status", "error")
NESTED = {"params": "param.", "units": "unit.", "metrics": "metric.", "provenance": "prov."}


class Journal:
    """DIR/journal.jsonl opened to append (a torn last line cut off first)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / JOURNAL
        folder.mkdir(parents=True, exist_ok=True)
        self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        size = os.fstat(self._fd).st_size
        if size:
            with open(self.path, "rb") as f:
                data = f.read()
            keep = data.rfind(b"\n") + 1
            if keep != size:
                os.ftruncate(self._fd, keep)

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        """One point's rows, each line in one write(), then fsync: on disk before the next point."""
        for row in rows:
            line = (json.dumps(row, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
            written = os.write(self._fd, line)
            while written < len(line):  # a short write (a full disk, a signal): the rest, not a new line
                written += os.write(self._fd, line[written:])
        os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_journal(path: Path) -> list[dict[str, Any]]:
    """Every row of a journal; a torn last line (no newline: the write was cut short) is skipped,
    a line that does not parse elsewhere is an error naming it."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as e:
        raise SweepError(f"{path}: cannot read the journal ({e.strerror})") from None
    lines = data.split(b"\n")
    rows = []
    for n, line in enumerate(lines[:-1], 1):  # the last piece has no newline: torn, or empty
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise SweepError(f"{path}:{n}: not a journal row ({e})") from None
        if not isinstance(row, dict) or not all(k in row for k in ("key", "controller", "status")):
            raise SweepError(f"{path}:{n}: not a journal row (expected an object with key, controller, status)")
        rows.append(row)
    return rows


def flatten_row(row: dict[str, Any]) -> dict[str, Any]:
    """A row as a Parquet record: the top-level fields, then param./unit./metric./prov. columns."""
    flat = {k: row.get(k) for k in ROW_FIELDS}
    for name, prefix in NESTED.items():
        for k, v in (row.get(name) or {}).items():
            flat[prefix + k] = v
    return flat


def compact(folder: Path, rows: Sequence[dict[str, Any]] | None = None) -> Path:
    """Write DIR/results.parquet from the journal's rows (or `rows`); returns its path."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = read_journal(folder / JOURNAL) if rows is None else rows
    flat = [flatten_row(r) for r in rows]
    names: dict[str, None] = dict.fromkeys(ROW_FIELDS)
    for r in flat:
        names.update(dict.fromkeys(r))
    columns = {n: _column(pa, [r.get(n) for r in flat]) for n in names}
    table = pa.table(columns)
    out = folder / PARQUET
    tmp = folder / (PARQUET + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, out)
    return out


def _column(pa: Any, values: list[Any]) -> Any:
    """One type per column: bool, int64, float64, else string (a key whose values mix numbers and
    words, e.g. a choice, keeps each as its JSON text)."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values], pa.string())
