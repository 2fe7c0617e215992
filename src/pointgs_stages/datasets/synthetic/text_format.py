"""The text writer of the synthetic dataset: vectorised ``x y z r g b`` lines of the S3DIS annotation files."""

from __future__ import annotations

import numpy as np


def format_rows(columns: list[tuple[np.ndarray, int]]) -> bytes:
    """Formats integer columns as space-separated text lines, vectorised (about 30x faster than ``%`` formatting).

    Args:
        columns: ``(values, decimals)`` per column: integers [N] int64 written as ``values / 10**decimals`` with
            exactly ``decimals`` digits after the point (``(-5, 3)`` -> ``-0.005``, ``(255, 0)`` -> ``255``).

    Returns:
        ASCII bytes, one line per row, ending with a newline.
    """
    n = len(columns[0][0])
    lengths, digits = [], []
    for values, decimals in columns:
        whole = np.abs(values) // 10**decimals
        count = np.ones(n, np.int64)
        rest = whole // 10
        while np.any(rest > 0):
            count += rest > 0
            rest //= 10
        digits.append(count)
        lengths.append((values < 0) + count + (decimals + 1 if decimals else 0))
    widths = np.stack(lengths, axis=1) + 1  # + the separator
    row_width = widths.sum(axis=1)
    row_start = np.concatenate([[0], np.cumsum(row_width)[:-1]])
    token_start = row_start[:, None] + np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(widths, 1)[:, :-1]], 1)
    buffer = np.full(int(row_width.sum()), ord(" "), np.uint8)
    for c, (values, decimals) in enumerate(columns):
        start = token_start[:, c]
        negative = values < 0
        buffer[start[negative]] = ord("-")
        position = start + lengths[c] - 1  # the token's last character, written right to left
        remaining = np.abs(values)
        for _ in range(decimals):
            buffer[position] = ord("0") + remaining % 10
            remaining = remaining // 10
            position = position - 1
        if decimals:
            buffer[position] = ord(".")
            position = position - 1
        for k in range(int(digits[c].max())):
            active = k < digits[c]
            buffer[position[active]] = ord("0") + remaining[active] % 10
            remaining = remaining // 10
            position = position - 1
    buffer[row_start + row_width - 1] = ord("\n")
    return buffer.tobytes()


def format_rows_reference(columns: list[tuple[np.ndarray, int]]) -> bytes:
    """Obviously-correct (slow) version of :func:`format_rows`, for tests."""
    lines = []
    for row in zip(*(values.tolist() for values, _ in columns)):
        words = []
        for value, (_, decimals) in zip(row, columns):
            sign = "-" if value < 0 else ""
            whole, frac = divmod(abs(value), 10**decimals)
            words.append(f"{sign}{whole}.{frac:0{decimals}d}" if decimals else f"{sign}{whole}")
        lines.append(" ".join(words) + "\n")
    return "".join(lines).encode("ascii")


def _format_points(table: np.ndarray, origin: np.ndarray) -> bytes:
    """``x y z r g b`` lines (millimetre precision) of points given in room coordinates [n, 6]."""
    millimetres = np.rint((table[:, :3] + origin) * 1000).astype(np.int64)
    colours = table[:, 3:].astype(np.int64)
    return format_rows([(millimetres[:, i], 3) for i in range(3)] + [(colours[:, i], 0) for i in range(3)])
