"""Number formatting for the report's Markdown tables."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["ci", "num", "pct", "pvalue", "table"]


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
