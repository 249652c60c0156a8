"""What a facility observes about itself, and what of it may leave in a reply.

A facility's reply to the server carries its released tiers and a few numbers. Most of the
monitoring numbers it computes are **un-noised statistics of its private data**: the mean
training loss over its Poisson batch, the closed-loop evaluation of the deployed model on its
own plant (``eval.*`` every round, the long final evaluation), even how long its round took.
None of them is covered by the DP guarantee, so by default none of them travels:

* the reply's metrics are only :func:`public_metrics`: ``num-examples`` (the size of the
  facility's training window, fixed by the data schedule of the run, not by the data's
  values), the cumulative ``local-steps`` (E per round, a schedule), ``facility-index`` and
  the ``privacy.*`` epsilons (functions of the schedule and the noise multipliers);
* everything else is written to the facility's own :class:`~hierfedcea.clients.store.
  FacilityStore` as one line of ``observations.jsonl`` per message (:func:`record`);
* a simulation harness, which shares the machine with every simulated facility, reads those
  lines back (:class:`ObservationReader`) and merges them into its per-facility metrics, so
  ``rounds.jsonl`` and ``final.json`` look as they always did. A server of a deployment has no
  access to the facilities' disks and sees only the replies.

``privacy.send-metrics=true`` puts the monitoring metrics back into the replies, outside the
guarantee. Plain Python (no Flower import): the ClientApp and the engine both use it.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hierfedcea.clients.store import FacilityStore, store_base

__all__ = [
    "OBSERVATIONS",
    "PUBLIC_METRICS",
    "ObservationReader",
    "facility_store_base",
    "is_public",
    "job_directory",
    "public_metrics",
    "record",
]

#: Entry name of the observations in a facility's store (``observations.jsonl``).
OBSERVATIONS = "observations"
#: Reply metrics that are not statistics of the facility's data (everything ``privacy.*`` too).
PUBLIC_METRICS: frozenset[str] = frozenset({"num-examples", "local-steps", "facility-index"})
_PUBLIC_PREFIX = "privacy."


def facility_store_base(node_config: Mapping[str, Any], output_dir: str, run_id: int) -> Path:
    """Where the facilities of a run keep their stores, as both a facility and the harness see it.

    :func:`~hierfedcea.clients.store.store_base` with the run's ``output-dir`` only if it is
    absolute: a relative one would resolve against each process's own working directory, and
    the simulation engine's workers need not share the ServerApp's; then the per-run cache
    directory (same user, same machine) is used.
    """
    absolute = output_dir if output_dir and Path(output_dir).expanduser().is_absolute() else None
    return store_base(node_config, absolute, run_id)


def job_directory(job_name: str | None, job_index: int) -> str:
    """A job's directory name in the stores: its name (unsafe characters as ``_``) or ``job<i>``."""
    if not job_name:
        return f"job{int(job_index)}"
    safe = re.sub(r"[^A-Za-z0-9._-]", "_", job_name)
    return safe if safe[0].isalnum() else f"j{safe}"


def is_public(key: str) -> bool:
    """True if metric ``key`` may travel in a reply under the DP guarantee."""
    return key in PUBLIC_METRICS or key.startswith(_PUBLIC_PREFIX)


def public_metrics(metrics: Mapping[str, float]) -> dict[str, float]:
    """The metrics of ``metrics`` that may leave the facility (:func:`is_public`)."""
    return {k: v for k, v in metrics.items() if is_public(k)}


def record(store: FacilityStore, kind: str, server_round: int, metrics: Mapping[str, Any]) -> None:
    """Append one observation: ``{"kind", "round", "metrics"}`` to the facility's store.

    Parameters
    ----------
    store : FacilityStore
        The facility's store for the job.
    kind : {"train", "evaluate"}
        Which message the metrics answer.
    server_round : int
        The message's round.
    metrics : mapping
        Every metric the facility computed (public ones included, so the line is complete).
    """
    clean = {k: float(v) for k, v in metrics.items()}
    finite = {k: v for k, v in clean.items() if v == v and abs(v) != float("inf")}
    store.append_jsonl(
        OBSERVATIONS,
        {
            "kind": kind,
            "round": int(server_round),
            "metrics": finite,
            "non_finite": {k: str(v) for k, v in clean.items() if k not in finite},
        },
    )


class ObservationReader:
    """Reads the facilities' observations of one job as they are appended (simulation only).

    Lines that were already in the files when the reader was made (an earlier run into the
    same directory) are skipped; after that each call reads only what was appended since.

    Parameters
    ----------
    base : Path
        Base directory of the run's facility stores (:func:`~hierfedcea.clients.store.
        store_base`).
    job : str
        The job's directory name (the ``job-name`` the server sends).
    """

    def __init__(self, base: Path, job: str) -> None:
        self.base = Path(base)
        self.job = job
        self._offsets: dict[Path, int] = {p: p.stat().st_size for p in self._files()}
        self._seen: dict[tuple[str, int], dict[str, dict[str, float]]] = {}

    def _files(self) -> list[Path]:
        if not self.base.is_dir():
            return []
        return sorted(self.base.glob(f"*/{self.job}/{OBSERVATIONS}.jsonl"))

    def _read_new(self) -> None:
        for path in self._files():
            facility = path.parent.parent.name
            start = self._offsets.get(path, 0)
            with path.open("rb") as fh:
                fh.seek(start)
                data = fh.read()
            end = data.rfind(b"\n") + 1  # a line still being written waits for the next call
            self._offsets[path] = start + end
            for line in data[:end].splitlines():
                try:
                    entry = json.loads(line)
                except json.JSONDecodeError:
                    continue
                metrics = {k: float(v) for k, v in entry.get("metrics", {}).items()}
                metrics.update({k: float(v) for k, v in entry.get("non_finite", {}).items()})
                key = (str(entry.get("kind")), int(entry.get("round", -1)))
                self._seen.setdefault(key, {})[facility] = metrics

    def __call__(self, server_round: int, kind: str) -> dict[str, dict[str, float]]:
        """``{facility id: metrics}`` observed for ``kind`` messages of ``server_round``."""
        self._read_new()
        return dict(self._seen.pop((kind, int(server_round)), {}))
