"""Number formatting for the report's Markdown tables."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = ["ci", "interval", "num", "paired_interval", "pct", "pvalue", "side_by_side", "table"]


def _ok(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def num(value: Any, digits: int = 3) -> str:
    """A number with ``digits`` decimals ("-" if missing or not finite)."""
    return f"{value:.{digits}f}" if _ok(value) else "-"


def ci(mean: Any, half: Any, digits: int = 3) -> str:
    """``mean ± half`` (just the mean when the half-width is unknown, e.g. one seed)."""
    if not _ok(mean):
        return "-"
    if not _ok(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def pct(value: Any, digits: int = 1, signed: bool = True) -> str:
    """A percentage."""
    if not _ok(value):
        return "-"
    return f"{value:+.{digits}f} %" if signed else f"{value:.{digits}f} %"


def pvalue(value: Any) -> str:
    """A p-value (scientific below 0.001)."""
    if not _ok(value):
        return "-"
    return f"{value:.3f}" if value >= 0.001 else f"{value:.1e}"


def table(header: list[str], rows: list[list[str]]) -> str:
    """A Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def interval(mean: Any, low: Any, high: Any, digits: int = 4, unit: str = "") -> str:
    """A paired difference and its interval: ``+0.0012 [-0.0003, +0.0027]`` (signed).

    ``"-"`` without a mean; the mean alone (``"(no interval)"``) without an interval.
    """
    if not _ok(mean):
        return "-"
    if not (_ok(low) and _ok(high)):
        return f"{mean:+.{digits}f}{unit} (no interval)"
    return f"{mean:+.{digits}f} [{low:+.{digits}f}, {high:+.{digits}f}]{unit}"


def paired_interval(d: Mapping[str, Any], prefix: str, digits: int = 4) -> str:
    """:func:`interval` of the ``{prefix}_mean/_low/_high`` fields of a summary row."""
    return interval(
        d.get(f"{prefix}_mean"), d.get(f"{prefix}_low"), d.get(f"{prefix}_high"), digits
    )


def side_by_side(
    keys: Sequence[str],
    values: Sequence[str],
    per_protocol: Mapping[str, Sequence[tuple[Sequence[str], Sequence[str]]]],
) -> str:
    """One Markdown table of several protocols: key columns, then each value per protocol.

    ``per_protocol`` maps a protocol to its rows ``(key cells, value cells)``; rows with the
    same key cells are one line, in first-seen order, and a protocol without that row shows
    ``-``.  With one protocol the headers are the plain value names; with several, each value
    column is repeated once per protocol (``RMSE (paper)``, ``RMSE (credible)``) side by side.
    """
    protocols = list(per_protocol)
    order: dict[tuple[str, ...], None] = {}
    cells: dict[tuple[str, tuple[str, ...]], Sequence[str]] = {}
    for p, rows in per_protocol.items():
        for key, vals in rows:
            order[tuple(key)] = None
            cells[(p, tuple(key))] = vals
    if len(protocols) > 1:
        header = [*keys, *(f"{v} ({p})" for v in values for p in protocols)]
    else:
        header = [*keys, *values]
    lines = []
    for key in order:
        row = list(key)
        for i in range(len(values)):
            for p in protocols:
                got = cells.get((p, key))
                row.append(str(got[i]) if got is not None else "-")
        lines.append(row)
    return table(header, lines)
