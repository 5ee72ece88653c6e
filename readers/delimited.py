"""CSV / TXT tables with a header line: one particle per row, one quantity per column.

Conventions:

* Delimiter: the first of ``;``, tab, ``,``, whitespace that splits the first data row
  into (mostly) numbers.  A trailing delimiter at the end of each line (DualSPHysics) is fine.
* Header: the first data row is the first line (of the first 500) whose fields are mostly
  numbers; the header is the closest line above it with as many fields (a leading ``#``,
  ``%`` or ``//`` is stripped, so ``# x y z`` works).  Lines above the header are a
  preamble (comments, DualSPHysics ``Case:...;`` lines) searched for support-radius hints.
  Without a header the columns are named ``x, y, z, col3, col4 ...`` (with a warning).
* Column names: surrounding quotes and units in brackets are stripped
  (``"Pos.x [m]" -> "Pos.x"``, units kept in ``metadata["units"]``); ``x, y, z``,
  ``pos.x/.y/.z``, ``Points:0/1/2`` ... give the positions, other component triples become
  one (N, 3) attribute (``Vel.x, Vel.y, Vel.z -> Vel``).
* DualSPHysics (PartVTK ``-savecsv``, MeasureTool) writes ``;``-separated files with units:
  ``Pos.x [m];Pos.y [m];Pos.z [m];Idp;Vel.x [m/s];Vel.y [m/s];Vel.z [m/s];Rhop [kg/m^3];Type;Mk;``
  A decimal comma (European spreadsheet export with ``;`` delimiter) is accepted.
* Column types: a column whose first value is written as an integer (no ``.``/exponent) and
  whose values are all integers becomes int32 (int64 when needed); others float32 (the
  positions float64: the dispatcher keeps their detail far from zero, kernels/particles.py
  recentring_origin).
* Non-numeric columns are skipped with a warning.  Rows with a different number of fields
  than the header are an error (naming the row).
* A header without rows is a valid frame with 0 particles (emitters start empty).
* A support radius may be given in a comment: ``# support_radius: 0.02`` or ``# h = 0.01``.
"""
from __future__ import annotations

import numpy as np

from ._common import (RawParticles, columns_to_particles, fail, parse_floats,
                      scalar_hints_from_lines, support_from_scalars)
from .budget import MAX_ATTRIBUTES, check_attribute_count, check_declared

EXTENSIONS = (".csv", ".txt")

_COMMENT = ("#", "%", "//")
# memory per byte of text (the bytes, the decoded text, the rows joined for parsing, the
# values) and per line (a str object and its list slot, twice)
_BYTES_PER_TEXT_BYTE = 4
_BYTES_PER_LINE = 2 * 64


def _is_number(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _mostly_numeric(toks, delim) -> bool:
    """At least half the fields are numbers (decimal commas count with ';'); a data row,
    possibly with a text column; a header row has (almost) no numbers."""
    num = sum(1 for t in toks if _is_number(t) or (delim == ";" and _is_number(t.replace(",", ".")))
              or (delim is not None and t == ""))
    return num >= 2 and 2 * num >= len(toks)


def _split(line: str, delim):
    if delim is None:
        return line.split()
    parts = [p.strip() for p in line.split(delim)]
    if parts and parts[-1] == "" and len(parts) > 1:
        parts = parts[:-1]                       # trailing delimiter
    return parts


def _sniff(header: str, first: str | None):
    """Pick the delimiter that splits header and first data row into the same count (> 1)."""
    for d in (";", "\t", ","):
        if d in header and (first is None or d in first):
            nh = len(_split(header, d))
            if first is None or len(_split(first, d)) == nh:
                return d
    for d in (";", "\t", ","):
        if d in header:
            return d
    return None


def _strip_comment(line: str) -> str:
    s = line.strip()
    for c in _COMMENT:
        if s.startswith(c):
            return s[len(c):].strip()
    return s


def _check_fields(path, line: str, number: int, delim):
    """Refuse a line of more than MAX_ATTRIBUTES fields before it is split (a row of 5
    million commas would become 5 million columns)."""
    fields = line.count(delim) + 1 if delim is not None else len(line.split(None, MAX_ATTRIBUTES))
    check_attribute_count(path, fields, f"fields in line {number}")


def read(path, warnings: list, **_options) -> RawParticles:
    with open(path, "rb") as f:
        raw = f.read()
    n_lines = raw.count(b"\n") + 1
    check_declared(path, f"the text ({len(raw):,} bytes, {n_lines:,} lines)",
                   len(raw) * _BYTES_PER_TEXT_BYTE + n_lines * _BYTES_PER_LINE, copies=1)
    text = raw.decode("utf-8-sig", errors="replace")
    if not text.strip():
        fail(path, "text file contains no data (only whitespace)")

    lines = text.split("\n")
    comments = []
    # the first data row: the first line (within the first 500) that is all numbers for some
    # delimiter; the header is the closest line above it with as many fields
    data_start, delim, ncols = None, None, 0
    for i, ln in enumerate(lines[:500]):
        s = ln.strip()
        if not s or s.startswith(_COMMENT):
            continue
        for d in (";", "\t", ",", None):
            if d is not None and d not in s:
                continue
            _check_fields(path, s, i + 1, d)
            toks = _split(s, d)
            if toks and _mostly_numeric(toks, d):
                data_start, delim, ncols = i, d, len(toks)
                break
        if data_start is not None:
            break

    names = None
    if data_start is None:
        # no numeric row: a header-only table (0 particles) or not a table at all
        hdr = next((i for i, ln in enumerate(lines) if ln.strip() and not ln.strip().startswith(_COMMENT)), None)
        if hdr is None:
            fail(path, "text file has only comment lines, no header and no data")
        for d in (";", "\t", ",", None):
            _check_fields(path, lines[hdr], hdr + 1, d)
        delim = _sniff(lines[hdr].strip(), None)
        names = _split(lines[hdr].strip(), delim)
        comments = [ln for ln in lines[:hdr] if ln.strip()]
        data_start = hdr + 1
        rest = [ln for ln in lines[data_start:] if ln.strip() and not ln.strip().startswith(_COMMENT)]
        if rest:
            fail(path, f"no numeric data rows found (first row after the header: {rest[0].strip()[:60]!r})")
    else:
        for k in range(data_start - 1, -1, -1):
            s = lines[k].strip()
            if not s:
                continue
            cand = _strip_comment(s)
            toks = _split(cand, delim)
            if len(toks) == ncols and not _mostly_numeric(toks, delim):
                names = toks
                comments = [ln for ln in lines[:k] if ln.strip()]
                break
            if not s.startswith(_COMMENT):
                break                 # a non-comment line that is no header: stop looking
        if names is None:
            comments = [ln for ln in lines[:data_start] if ln.strip()]
            if ncols < 3:
                fail(path, f"no header line and only {ncols} columns; need x, y, z")
            names = ["x", "y", "z"] + [f"col{k}" for k in range(3, ncols)]
            warnings.append(f"{path}: no header line; columns taken as {', '.join(names)}")
    names = [n.strip().strip('"').strip("'") for n in names]
    ncols = len(names)
    if ncols == 0:
        fail(path, "empty header line")

    body_lines = lines[data_start:]
    rows = [ln for ln in body_lines if ln.strip() and not ln.strip().startswith(_COMMENT)]
    comments += [ln for ln in body_lines if ln.strip().startswith(_COMMENT)]
    nrows = len(rows)

    # field count of every row (C-speed str methods, no per-value Python work)
    if delim is None:
        counts = [len(r.split()) for r in rows]
    else:
        counts = [r.count(delim) + 1 - (1 if r.rstrip().endswith(delim) else 0) for r in rows]
    for k, c in enumerate(counts):
        if c != ncols:
            fail(path, f"row {k + 1} of the data (line {data_start + body_lines.index(rows[k]) + 1}) "
                       f"has {c} fields, the header has {ncols} ({', '.join(names)})")

    columns = None
    if nrows:
        joined = "\n".join(rows)
        if delim is not None:
            joined = joined.replace(delim, " ")
        values = parse_floats(joined)
        if values.size == nrows * ncols:
            table = values.reshape(nrows, ncols)
            columns = [table[:, c] for c in range(ncols)]
        else:
            columns = _slow_columns(path, rows, delim, names, warnings)
    else:
        columns = [np.zeros(0) for _ in names]
        warnings.append(f"{path}: header but no data rows: 0 particles")

    first_row = _split(rows[0], delim) if nrows else []
    typed = []
    for c, (name, col) in enumerate(zip(names, columns)):
        if col is None:
            continue
        typed.append((name, _type_column(col, first_row[c] if c < len(first_row) else "")))

    units: dict = {}
    positions, attributes = columns_to_particles(path, typed, warnings, units)
    attributes = {name: arr.astype(np.float32) if arr.dtype == np.float64 else arr for name, arr in attributes.items()}
    hints = scalar_hints_from_lines(_strip_comment(c) for c in comments)
    support, src = support_from_scalars(hints)
    meta = {"format": "csv", "delimiter": delim or "whitespace", "columns": names}
    if units:
        meta["units"] = units
    if src:
        meta["support_radius_source"] = f"comment: {src}"
    return RawParticles(positions=positions, attributes=attributes, support_radius=support,
                        metadata=meta)


def _type_column(col: np.ndarray, first_token: str) -> np.ndarray:
    col = np.asarray(col, dtype=np.float64)
    tok = first_token.strip().lower()
    looks_int = tok != "" and not any(ch in tok for ch in ".en,i")
    if looks_int and col.size and np.isfinite(col).all() and (col == np.round(col)).all():
        if np.abs(col).max() < 2**31:
            return col.astype(np.int32)
        return col.astype(np.int64)
    if looks_int and col.size == 0:
        return col.astype(np.int32)
    return col                      # float64 until the positions are taken out (read)


def _slow_columns(path, rows, delim, names, warnings):
    """Per-column parsing for tables the fast path could not take (text, empty fields,
    decimal commas)."""
    table = [_split(r, delim) for r in rows]
    for k, fields in enumerate(table):          # the fast count can differ (blank fields at the end)
        if len(fields) != len(names):
            fail(path, f"row {k + 1} of the data has {len(fields)} fields, the header has {len(names)} "
                       f"({', '.join(names)})")
    out = []
    for c, name in enumerate(names):
        col = [t[c] for t in table]
        arr = None
        try:
            arr = np.array([float(v) if v != "" else np.nan for v in col], dtype=np.float64)
        except ValueError:
            if delim == ";":
                try:
                    arr = np.array([float(v.replace(",", ".")) if v != "" else np.nan for v in col])
                except ValueError:
                    arr = None
        if arr is None:
            warnings.append(f"{path}: column '{name}' is not numeric (e.g. {col[0]!r}): skipped")
        elif np.isnan(arr).any() and any(v == "" for v in col):
            warnings.append(f"{path}: column '{name}' has {sum(v == '' for v in col)} empty fields "
                            "(read as NaN)")
        out.append(arr)
    return out
