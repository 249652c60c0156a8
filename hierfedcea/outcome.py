"""What a finished job's output directory says: the numbers its summary and figure show.

Everything is read from the files a run writes (:mod:`hierfedcea.results`): ``config.json``
(the job's configuration), ``rounds.jsonl`` (per round: each facility's metrics, bytes) and
``final.json`` (the final evaluation of each facility's deployed model), so it does not
matter how the metrics reached those files. No flwr, no torch.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hierfedcea.config import RunConfig, from_run_config
from hierfedcea.results import read_final, read_rounds

__all__ = ["JobOutcome", "RoundSeries", "crop_families", "read_outcome"]

#: The headline metric (closed-loop RMSE of VPD, kPa) in final.json and, prefixed, rounds.jsonl.
RMSE = "rmse_vpd_kpa"
EVAL_RMSE = f"eval.{RMSE}"
ENERGY = "energy_kwh_m2_day"
EPS_RDP = "privacy.epsilon-joint-rdp"
EPS_PLD = "privacy.epsilon-joint-pld"


def _finite(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value) if math.isfinite(value) else None


def _column(per_facility: dict[str, dict[str, Any]], key: str) -> dict[str, float]:
    out = {}
    for fid, metrics in per_facility.items():
        value = _finite(metrics.get(key)) if isinstance(metrics, dict) else None
        if value is not None:
            out[fid] = value
    return out


@dataclass(frozen=True)
class RoundSeries:
    """Per-round fleet statistics of the per-round evaluation and the privacy spent.

    Attributes
    ----------
    rounds : list of int
        Server rounds with a record.
    model_rounds : list of int
        The model each round's evaluation saw (facilities evaluate what they received: the
        model after ``round - 1`` aggregations).
    mean, median, worst : list of float
        Fleet mean, median and maximum of the facilities' RMSE of VPD (kPa); NaN where a
        round has no evaluation.
    epsilon_rdp : list of float
        Largest joint epsilon (RDP) spent by any facility after each round; NaN if none.
    """

    rounds: list[int] = field(default_factory=list)
    model_rounds: list[int] = field(default_factory=list)
    mean: list[float] = field(default_factory=list)
    median: list[float] = field(default_factory=list)
    worst: list[float] = field(default_factory=list)
    epsilon_rdp: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class JobOutcome:
    """A job's results as its output directory records them.

    Attributes
    ----------
    name : str
        The job's name.
    directory : Path
        Its output directory.
    cfg : RunConfig
        Its configuration (from ``config.json``).
    series : RoundSeries
        Per-round statistics.
    final_rmse : dict
        ``{facility id: RMSE of VPD (kPa)}`` of the final evaluation (empty if none).
    final_energy : dict
        ``{facility id: energy (kWh m^-2 day^-1)}`` of the final evaluation.
    epsilon : dict
        Joint epsilon spent, largest over facilities, by accountant (``"rdp"``, ``"pld"``),
        from the final evaluation (else the last round); only accountants that reported.
    bytes_up, bytes_down : float or None
        Bytes sent by / to all facilities over the run, extrapolated from the rounds that
        were sized (every ``engine.bytes-every`` rounds; one round's messages have the same
        size every round); None if no round was sized.
    sized_rounds : int
        Rounds whose messages were sized.
    failed : str or None
        Why the job failed, if it did.
    missing_replies : int
        Facilities whose final evaluation did not reply.
    """

    name: str
    directory: Path
    cfg: RunConfig
    series: RoundSeries
    final_rmse: dict[str, float]
    final_energy: dict[str, float]
    epsilon: dict[str, float]
    bytes_up: float | None
    bytes_down: float | None
    sized_rounds: int
    failed: str | None = None
    missing_replies: int = 0

    @property
    def rounds_done(self) -> int:
        """Rounds recorded."""
        return max(self.series.rounds, default=0)

    def final_stat(self, stat: str) -> float | None:
        """``"mean"``, ``"median"`` or ``"max"`` of the final RMSE of VPD over facilities."""
        values = np.array(list(self.final_rmse.values()), dtype=float)
        if values.size == 0:
            return None
        if stat == "mean":
            return float(values.mean())
        if stat == "median":
            return float(np.median(values))
        if stat == "max":
            return float(values.max())
        raise ValueError(f"stat must be 'mean', 'median' or 'max'. Found {stat!r}")

    def worst_facility(self) -> str | None:
        """The facility with the largest final RMSE of VPD."""
        if not self.final_rmse:
            return None
        return max(self.final_rmse, key=self.final_rmse.__getitem__)


def _series(rounds: list[dict[str, Any]]) -> RoundSeries:
    series = RoundSeries()
    for record in sorted(rounds, key=lambda r: int(r.get("round", 0))):
        facilities = record.get("facilities") or {}
        rmse = np.array(list(_column(facilities, EVAL_RMSE).values()), dtype=float)
        eps = list(_column(facilities, EPS_RDP).values())
        series.rounds.append(int(record.get("round", 0)))
        series.model_rounds.append(int(record.get("eval_model_round", series.rounds[-1] - 1)))
        series.mean.append(float(rmse.mean()) if rmse.size else math.nan)
        series.median.append(float(np.median(rmse)) if rmse.size else math.nan)
        series.worst.append(float(rmse.max()) if rmse.size else math.nan)
        series.epsilon_rdp.append(max(eps) if eps else math.nan)
    return series


def _traffic(
    rounds: list[dict[str, Any]], num_rounds: int
) -> tuple[float | None, float | None, int]:
    sized = [r for r in rounds if r.get("bytes_up") or r.get("bytes_down")]
    if not sized:
        return None, None, 0
    up = np.mean([sum((r.get("bytes_up") or {}).values()) for r in sized])
    down = np.mean([sum((r.get("bytes_down") or {}).values()) for r in sized])
    return float(up) * num_rounds, float(down) * num_rounds, len(sized)


def read_outcome(directory: Path) -> JobOutcome:
    """Read a job's output directory (``config.json`` is required, the rest may be missing).

    Raises
    ------
    FileNotFoundError
        If ``directory`` has no ``config.json``.
    """
    directory = Path(directory)
    config = json.loads((directory / "config.json").read_text(encoding="utf-8"))
    cfg = from_run_config(config["run_config"])
    rounds = read_rounds(directory)
    final = read_final(directory) if (directory / "final.json").exists() else {}
    facilities = final.get("facilities") or {}
    epsilon = {}
    last = (rounds[-1].get("facilities") or {}) if rounds else {}
    for acc, key in (("rdp", EPS_RDP), ("pld", EPS_PLD)):
        values = _column(facilities, key) or _column(last, key)
        if values:
            epsilon[acc] = max(values.values())
    series = _series(rounds)
    up, down, sized = _traffic(rounds, max(series.rounds, default=0))
    return JobOutcome(
        name=str(config.get("job", directory.name)),
        directory=directory,
        cfg=cfg,
        series=series,
        final_rmse=_column(facilities, RMSE),
        final_energy=_column(facilities, ENERGY),
        epsilon=epsilon,
        bytes_up=up,
        bytes_down=down,
        sized_rounds=sized,
        failed=final.get("failed"),
        missing_replies=int(final.get("missing_replies", 0) or 0),
    )


def crop_families(cfg: RunConfig) -> dict[str, str]:
    """``{facility id: crop family}`` of the job's fleet (derived from its configuration)."""
    from hierfedcea.sim import make_fleet

    fleet = make_fleet(
        num_facilities=cfg.fleet.num_facilities,
        heterogeneity=cfg.fleet.heterogeneity,
        seed=cfg.seed,
    )
    return {f.facility_id: f.crop_family for f in fleet}
