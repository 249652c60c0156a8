"""Read the outputs of an experiment run: the manifest, each job's final and per-round metrics.

Every method — federated (``flwr run``) or pooled — leaves the same ``config.json`` and
``final.json``; federated jobs also leave ``rounds.jsonl``.  :class:`Outputs` maps each
experiment's rows (from ``manifest.json``) to :class:`JobOutput` s that read those files
lazily and answer the questions the analyses ask (fleet mean of a metric, a facility's
per-round curve, which facilities attacked).  An experiment run under several protocols has
rows of each; :meth:`Outputs.for_protocol` is the view of one protocol's rows, which is what
every analysis reads.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from hierfedcea.clients.algorithms import _attackers
from hierfedcea.clients.facility import facility_of
from hierfedcea.config import RunConfig, from_run_config
from hierfedcea.errors import ConfigError
from hierfedcea.results import read_final, read_rounds

__all__ = ["JobOutput", "Outputs", "RowOutput"]


@dataclass
class JobOutput:
    """One job's outputs (read on first use).

    Attributes
    ----------
    name : str
        Job name.
    directory : Path
        Its directory.
    """

    name: str
    directory: Path
    _rounds: list[dict[str, Any]] | None = field(default=None, init=False, repr=False)

    @cached_property
    def meta(self) -> dict[str, Any]:
        """``config.json``."""
        data: dict[str, Any] = json.loads((self.directory / "config.json").read_text())
        return data

    @cached_property
    def config(self) -> RunConfig:
        """The job's configuration."""
        return from_run_config(self.meta["run_config"])

    @cached_property
    def final(self) -> dict[str, Any]:
        """``final.json``."""
        return read_final(self.directory)

    @property
    def failed(self) -> str | None:
        """Why the job failed, or None."""
        reason = self.final.get("failed")
        return str(reason) if reason else None

    @property
    def pooled(self) -> bool:
        """Whether it is a pooled (non-federated) baseline."""
        return "pooled" in self.meta

    @property
    def facilities(self) -> dict[str, dict[str, float]]:
        """Final per-facility metrics ``{facility id: {metric: value}}``."""
        data: dict[str, dict[str, float]] = self.final.get("facilities", {})
        return data

    def rounds(self) -> list[dict[str, Any]]:
        """The per-round records (empty for pooled baselines); cached after the first read."""
        if self._rounds is None:
            self._rounds = read_rounds(self.directory)
        return self._rounds

    def drop_rounds(self) -> None:
        """Forget the cached per-round records (they can be large)."""
        self._rounds = None

    # -------------------------------------------------------------- facilities
    @cached_property
    def facility_ids(self) -> list[str]:
        """Facility ids in fleet order (index 0 first)."""
        cfg = self.config
        return [facility_of(cfg, i).facility_id for i in range(cfg.fleet.num_facilities)]

    @cached_property
    def attackers(self) -> frozenset[str]:
        """Ids of the facilities that corrupt their updates (empty without an attack)."""
        cfg = self.config
        if cfg.attack.kind == "none":
            return frozenset()
        # the same draw the facilities make (hierfedcea.clients.algorithms)
        indices = _attackers(cfg.fleet.num_facilities, cfg.attack.fraction, cfg.seed)
        return frozenset(self.facility_ids[i] for i in indices)

    def values(self, metric: str, facilities: Iterable[str] | None = None) -> dict[str, float]:
        """Final ``metric`` of each facility (all, or only ``facilities``)."""
        wanted = set(self.facilities) if facilities is None else set(facilities)
        out = {}
        for fid, metrics in self.facilities.items():
            value = metrics.get(metric)
            if fid in wanted and value is not None:
                out[fid] = float(value)
        return out

    def fleet_mean(self, metric: str, facilities: Iterable[str] | None = None) -> float:
        """Mean over facilities of the final ``metric`` (NaN if none)."""
        vals = [v for v in self.values(metric, facilities).values() if math.isfinite(v)]
        return float(np.mean(vals)) if vals else math.nan

    def fleet_max(self, metric: str, facilities: Iterable[str] | None = None) -> float:
        """Worst (max) facility's final ``metric`` (NaN if none)."""
        vals = [v for v in self.values(metric, facilities).values() if math.isfinite(v)]
        return float(np.max(vals)) if vals else math.nan

    # -------------------------------------------------------------- curves
    def curve(
        self, metric: str = "rmse_vpd_kpa", facilities: Iterable[str] | None = None
    ) -> tuple[list[int], list[float]]:
        """Per-round mean over ``facilities`` (default all) of ``eval.<metric>``.

        Returns ``(model rounds, values)``: the value of round r's record measures the
        model after ``r - 1`` aggregations (``eval_model_round``).
        """
        wanted = None if facilities is None else set(facilities)
        xs, ys = [], []
        for record in self.rounds():
            vals = [
                float(m[f"eval.{metric}"])
                for fid, m in record.get("facilities", {}).items()
                if (wanted is None or fid in wanted) and m.get(f"eval.{metric}") is not None
            ]
            vals = [v for v in vals if math.isfinite(v)]
            if vals:
                xs.append(int(record.get("eval_model_round", record["round"] - 1)))
                ys.append(float(np.mean(vals)))
        return xs, ys

    def bytes_per_round(self) -> dict[str, list[float]]:
        """Serialized bytes per facility in the sized rounds: ``{"up": [...], "down": [...]}``."""
        up: list[float] = []
        down: list[float] = []
        for record in self.rounds():
            up += [float(v) for v in record.get("bytes_up", {}).values()]
            down += [float(v) for v in record.get("bytes_down", {}).values()]
        return {"up": up, "down": down}


@dataclass(frozen=True)
class RowOutput:
    """One row of an experiment (its labels) with the job that computed it."""

    method: str
    variant: str
    axes: Mapping[str, Any]
    seed: int
    job: JobOutput
    protocol: str = ""


class Outputs:
    """The outputs of one experiment run directory.

    Parameters
    ----------
    output_dir : Path
        The directory ``hierfedcea-experiments`` wrote (holding ``manifest.json``).

    Attributes
    ----------
    protocol : str or None
        The protocol this view shows (None: every row; see :meth:`for_protocol`).
    """

    def __init__(self, output_dir: Path) -> None:
        self.output_dir = Path(output_dir).resolve()
        path = self.output_dir / "manifest.json"
        if not path.exists():
            raise ConfigError(f"no manifest.json in {self.output_dir}; run the experiments first")
        self.manifest: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        self._jobs: dict[str, JobOutput] = {}
        self.protocol: str | None = None

    @property
    def protocols(self) -> list[str]:
        """The protocols of the manifest's rows, in the order the experiments name them.

        ``[""]`` for a run without protocols (or a manifest written before they existed).
        """
        named: list[str] = []
        for meta in self.manifest.get("experiments", {}).values():
            named += list(meta.get("protocols", {}))
            named += [str(r.get("protocol", "")) for r in meta.get("rows", [])]
        return list(dict.fromkeys(named)) or [""]

    def protocol_overrides(self) -> dict[str, dict[str, Any]]:
        """Each protocol's overrides as the experiments recorded them (first one wins)."""
        out: dict[str, dict[str, Any]] = {p: {} for p in self.protocols}
        for meta in self.manifest.get("experiments", {}).values():
            for name, overrides in meta.get("protocols", {}).items():
                out[name] = out.get(name) or dict(overrides)
        return out

    def for_protocol(self, protocol: str) -> Outputs:
        """The view of one protocol's rows (same manifest, same cached job outputs)."""
        view = copy.copy(self)  # shallow: shares the manifest and the job cache
        view.protocol = protocol
        return view

    def _mine(self, row: Mapping[str, Any]) -> bool:
        return self.protocol is None or str(row.get("protocol", "")) == self.protocol

    @property
    def profile(self) -> str:
        """The profile the outputs were made with."""
        return str(self.manifest.get("profile", ""))

    @property
    def experiments(self) -> list[str]:
        """Experiments in the manifest."""
        return list(self.manifest.get("experiments", {}))

    def meta(self, experiment: str) -> dict[str, Any]:
        """An experiment's manifest entry (title, analysis parameters, seeds, rows).

        In a protocol's view the rows are that protocol's.
        """
        try:
            data: dict[str, Any] = self.manifest["experiments"][experiment]
        except KeyError:
            raise ConfigError(f"experiment {experiment!r} is not in {self.output_dir}") from None
        if self.protocol is None:
            return data
        return data | {"rows": [r for r in data["rows"] if self._mine(r)]}

    def job(self, name: str) -> JobOutput:
        """The outputs of job ``name``."""
        if name not in self._jobs:
            entry = self.manifest["jobs"].get(name)
            if entry is None or not entry.get("dir"):
                raise ConfigError(f"job {name!r} has no outputs in {self.output_dir}")
            self._jobs[name] = JobOutput(name, self.output_dir / entry["dir"])
        return self._jobs[name]

    def rows(self, experiment: str) -> Iterator[RowOutput]:
        """The experiment's rows whose job finished (failed or missing jobs are skipped)."""
        for row in self.meta(experiment)["rows"]:
            entry = self.manifest["jobs"].get(row["job"], {})
            if entry.get("status") != "done":
                continue
            yield RowOutput(
                row["method"],
                row["variant"],
                row["axes"],
                row["seed"],
                self.job(row["job"]),
                str(row.get("protocol", "")),
            )

    def missing(self, experiment: str) -> list[str]:
        """Jobs of the experiment that did not finish, with their status."""
        out = []
        for row in self.meta(experiment)["rows"]:
            status = self.manifest["jobs"].get(row["job"], {}).get("status", "not run")
            if status != "done":
                out.append(f"{row['job']}: {status}")
        return sorted(set(out))
