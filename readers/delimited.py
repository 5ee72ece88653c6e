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
# memory per byte of text (the bytes and the decoded text while it is decoded; then the lines
# and the values, parsed a chunk of rows at a time on every path: _parse_rows) and per line
# (a str object and its list slot, twice)
_BYTES_PER_TEXT_BYTE = 4
_BYTES_PER_LINE = 2 * 64
# text parsed at a time (_parse_rows): split into a string per field, a chunk takes ~10x its
# bytes, small beside any budget a file of many chunks passes
_CHUNK_BYTES = 1 << 18


def _is_number(tok: str, delim=None) -> bool:
    """``tok`` is a number (with ';', one with a decimal comma too: _number)."""
    try:
        float(tok)
        return True
    except ValueError:
        return delim == ";" and _is_number(tok.replace(",", "."))


def _mostly_numeric(toks, delim) -> bool:
    """At least half the fields are numbers (decimal commas count with ';'); a data row,
    possibly with a text column; a header row has (almost) no numbers."""
    num = sum(1 for t in toks if _is_number(t, delim) or (delim is not None and t == ""))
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
    names, columns, first_row, comments, delim = _read_table(path, _text_lines(path), warnings)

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


def text_cost(nbytes: int, n_lines: int) -> int:
    """Bytes reading a table of ``nbytes`` of text in ``n_lines`` lines takes, on every path."""
    return nbytes * _BYTES_PER_TEXT_BYTE + n_lines * _BYTES_PER_LINE


def _text_lines(path) -> list:
    """The file's lines, after checking the text's cost against the budget; the bytes and the
    decoded text are gone once the lines are made (each is one more copy of the file)."""
    with open(path, "rb") as f:
        raw = f.read()
    n_lines = raw.count(b"\n") + 1
    check_declared(path, f"the text ({len(raw):,} bytes, {n_lines:,} lines)", text_cost(len(raw), n_lines), copies=1)
    text = raw.decode("utf-8-sig", errors="replace")
    del raw
    if not text or text.isspace():
        fail(path, "text file contains no data (only whitespace)")
    return text.split("\n")


def _read_table(path, lines: list, warnings: list):
    """(names, columns, first data row's fields, comment lines, delimiter) of the table in
    ``lines``; the lines are freed when it returns, before the columns are typed and copied."""
    data_start, delim, names, comments = _find_header(path, lines, warnings)
    body_lines = lines[data_start:]
    rows = [ln for ln in body_lines if ln.strip() and not ln.strip().startswith(_COMMENT)]
    comments += [ln for ln in body_lines if ln.strip().startswith(_COMMENT)]
    _check_row_lengths(path, rows, body_lines, data_start, delim, names)
    if rows:
        columns = _parse_rows(path, rows, delim, names, warnings)
    else:
        columns = [np.zeros(0) for _ in names]
        warnings.append(f"{path}: header but no data rows: 0 particles")
    first_row = _split(rows[0], delim) if rows else []
    return names, columns, first_row, comments, delim


def _find_header(path, lines: list, warnings: list):
    """(index of the first data line, delimiter, column names, comment lines above the data)."""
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
    return data_start, delim, names, comments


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


def _check_row_lengths(path, rows, body_lines, data_start: int, delim, names):
    """Fail naming the first row whose field count is not the header's (C-speed str methods)."""
    for k, row in enumerate(rows):
        count = len(row.split()) if delim is None else row.count(delim) + 1 - row.rstrip().endswith(delim)
        if count != len(names):
            fail(path, f"row {k + 1} of the data (line {data_start + body_lines.index(row) + 1}) "
                       f"has {count} fields, the header has {len(names)} ({', '.join(names)})")


def _parse_rows(path, rows, delim, names, warnings) -> list:
    """The table's columns (float64; None for a column that is not numeric), parsed a chunk of
    rows at a time into one preallocated array: a chunk's text is joined and parsed at C speed,
    and only a chunk that does not parse so (empty fields, text columns) is split into a Python
    string per field. The memory beyond the lines is the values and one chunk, on every path,
    which is what the budget check of the text counts (_BYTES_PER_TEXT_BYTE)."""
    values = np.empty((len(rows), len(names)))
    numeric = [True] * len(names)
    empty = [0] * len(names)
    chunk_rows = max(1, _CHUNK_BYTES * len(rows) // max(sum(map(len, rows)), 1))
    for first in range(0, len(rows), chunk_rows):
        chunk = rows[first:first + chunk_rows]
        block = values[first:first + len(chunk)]
        if not _parse_chunk_fast(chunk, delim, block):
            _parse_chunk_fields(path, first, chunk, delim, names, block, numeric, empty, warnings)
    for name, count, ok in zip(names, empty, numeric):
        if ok and count:
            warnings.append(f"{path}: column '{name}' has {count} empty fields (read as NaN)")
    return [values[:, c] if ok else None for c, ok in enumerate(numeric)]


def _parse_chunk_fast(chunk, delim, block) -> bool:
    """Parse the rows of ``chunk`` into ``block`` as one text; False when they do not hold
    exactly one number per field (decimal commas are read with ';', as _number does)."""
    joined = "\n".join(chunk)
    if delim is not None:
        joined = joined.replace(delim, " ")
    if delim == ";":
        joined = joined.replace(",", ".")
    parsed = parse_floats(joined)
    if parsed.size != block.size:
        return False
    block[:] = parsed.reshape(block.shape)
    return True


def _number(field: str, delim) -> float:
    """One field's value: NaN when empty, a decimal comma read with ';'; ValueError when text."""
    if field == "":
        return np.nan
    try:
        return float(field)
    except ValueError:
        if delim != ";":
            raise
        return float(field.replace(",", "."))


def _parse_chunk_fields(path, first: int, chunk, delim, names, block, numeric, empty, warnings):
    """Parse the rows of ``chunk`` field by field into ``block``; a column with a field that is
    not a number is marked in ``numeric`` (skipped, with a warning naming that field), empty
    fields are counted in ``empty`` (NaN)."""
    table = [_split(r, delim) for r in chunk]
    for k, fields in enumerate(table):          # the fast count can differ (blank fields at the end)
        if len(fields) != len(names):
            fail(path, f"row {first + k + 1} of the data has {len(fields)} fields, the header has "
                       f"{len(names)} ({', '.join(names)})")
    for c, name in enumerate(names):
        if not numeric[c]:
            continue
        col = [t[c] for t in table]
        try:
            block[:, c] = [_number(v, delim) for v in col]
        except ValueError:
            numeric[c] = False
            example = next(v for v in col if v != "" and not _is_number(v, delim))
            warnings.append(f"{path}: column '{name}' is not numeric (e.g. {example!r}): skipped")
            continue
        empty[c] += col.count("")

