"""Logging of the app's processes: each event once, on Flower's console handler only.

Three things made a run's console noisy, all fixed by :func:`configure_app_logging`, which
the ServerApp and the ClientApp modules call when Flower loads them:

* Opacus calls ``logging.basicConfig`` when it is imported, which adds a handler to the root
  logger. Flower's ``flwr`` logger (level DEBUG, its own console handler at INFO) propagates
  to the root logger, so every Flower line was printed twice, the second time in Opacus's
  ``%(asctime)s:%(levelname)s:%(message)s`` format and at *every* level, DEBUG included.
  The handler Opacus added (recognised by that exact format) is removed.
* Flower's shutdown chatter (each ClientApp actor's "Manually terminating ..." warning and
  an empty INFO line) followed the run's summary; it is filtered out of the ``flwr`` logger.
* dp-accounting's RDP accountant warns through absl for every order it cannot evaluate
  ("_compute_log_a_frac failed to converge ...", dozens per facility and round, from every
  ClientApp worker, and relayed by Ray even after the summary). The ``absl`` logger is set
  to ERROR in the app's processes. The epsilon is unaffected: the accountant takes the
  minimum over the orders it could evaluate (an excluded order only cannot tighten it).

:class:`OncePerTemplate` is there for warnings worth seeing once.
"""

from __future__ import annotations

import logging

__all__ = ["OncePerTemplate", "configure_app_logging", "drop_import_time_root_handler"]

#: Format and date format of the root handler ``opacus.utils.module_utils`` installs at import.
_OPACUS_FORMAT = ("%(asctime)s:%(levelname)s:%(message)s", "%m/%d/%Y %H:%M:%S")

#: Unformatted messages of Flower's that only announce the end of a simulation.
_FLOWER_SHUTDOWN = frozenset({"Manually terminating %s", ""})


def drop_import_time_root_handler(root: logging.Logger | None = None) -> int:
    """Remove the root handler Opacus's import adds; return how many were removed."""
    root = root or logging.getLogger()
    removed = 0
    for handler in list(root.handlers):
        fmt = handler.formatter
        if fmt is not None and (fmt._fmt, fmt.datefmt) == _OPACUS_FORMAT:
            root.removeHandler(handler)
            removed += 1
    return removed


class _DropFlowerShutdown(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not (isinstance(record.msg, str) and record.msg.strip() in _FLOWER_SHUTDOWN)


class OncePerTemplate(logging.Filter):
    """Let each unformatted message (template) through once; drop its repeats."""

    def __init__(self) -> None:
        super().__init__()
        self.seen: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        """True the first time a template is logged."""
        key = str(record.msg)
        if key in self.seen:
            return False
        self.seen.add(key)
        return True


def _add_once(logger: logging.Logger, kind: type[logging.Filter]) -> None:
    if not any(isinstance(f, kind) for f in logger.filters):
        logger.addFilter(kind())


def configure_app_logging() -> None:
    """Apply this module's policy in the current process (idempotent)."""
    drop_import_time_root_handler()
    _add_once(logging.getLogger("flwr"), _DropFlowerShutdown)
    absl = logging.getLogger("absl")
    if absl.level != logging.ERROR:  # setLevel clears every logger's cache: once, not per job
        absl.setLevel(logging.ERROR)
