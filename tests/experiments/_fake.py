"""Hand-made run outputs for the experiment tests: job directories and manifests, no runs."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.results import JobRecorder

__all__ = ["IDS", "FakeRun", "K", "write_job", "write_manifest"]

K = 4
IDS = [f"F{i:02d}" for i in range(K)]


def write_job(
    root: Path,
    name: str,
    overrides: Mapping[str, Any],
    rmse: Sequence[float],
    curve: Sequence[Sequence[float | None]] = (),
    *,
    strategy: Sequence[Mapping[str, Any]] = (),
    final_extra: Mapping[str, float] | None = None,
    pooled: bool = False,
) -> Path:
    """A job directory as a run leaves it: config.json, rounds.jsonl, final.json.

    ``curve[r][k]`` is facility k's per-round RMSE in round r + 1 (model round r);
    ``strategy[r]`` the strategy report of round r + 1; ``rmse`` the final per-facility RMSE.
    """
    cfg = with_overrides(RunConfig(), {"num-facilities": len(rmse), **overrides})
    ids = [f"F{i:02d}" for i in range(len(rmse))]
    rec = JobRecorder(root / name)
    meta: dict[str, Any] = {"run_config": to_run_config(cfg), "job": name, "index": 0}
    if pooled:
        meta["pooled"] = {"method": cfg.strategy.name}
    rec.write_config(meta)
    for r in range(max(len(curve), len(strategy))):
        values = curve[r] if r < len(curve) else [None] * len(ids)
        record: dict[str, Any] = {
            "round": r + 1,
            "eval_model_round": r,
            "facilities": {
                fid: {"eval.rmse_vpd_kpa": v, "local-steps": float(5 * (r + 1))}
                for fid, v in zip(ids, values, strict=True)
                if v is not None
            },
            "bytes_up": {},
            "bytes_down": {},
        }
        if r < len(strategy):
            record["strategy"] = dict(strategy[r])
        rec.append_round(record)
    rec.write_final(
        {
            "facilities": {
                fid: {
                    "rmse_vpd_kpa": v,
                    "std_vpd_kpa": v,
                    "overshoot_pct": 10.0,
                    "energy_kwh_m2_day": 2.0,
                    **(final_extra or {}),
                }
                for fid, v in zip(ids, rmse, strict=True)
            }
        }
    )
    rec.close()
    return root / name


class FakeRun:
    """Collects fake jobs and rows, then writes the manifest of a run directory."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.jobs: dict[str, dict[str, Any]] = {}
        self.experiments: dict[str, dict[str, Any]] = {}

    def add(
        self,
        experiment: str,
        method: str,
        seed: int,
        overrides: Mapping[str, Any],
        rmse: Sequence[float],
        curve: Sequence[Sequence[float | None]] = (),
        *,
        variant: str = "",
        protocol: str = "",
        axes: Mapping[str, Any] | None = None,
        **kwargs: Any,
    ) -> str:
        """One row of ``experiment`` (and its job, written unless it exists)."""
        name = "-".join(p for p in (protocol, method, variant, f"seed{seed}") if p)
        name += "".join(f"-{v}" for v in (axes or {}).values())
        overrides = {"seed": seed, **overrides}
        if name not in self.jobs:
            write_job(self.root, name, overrides, rmse, curve, **kwargs)
            full = {"num-facilities": len(rmse), **overrides}
            kind = "pooled" if kwargs.get("pooled") else "federated"
            self.jobs[name] = {"status": "done", "dir": name, "overrides": full, "kind": kind}
        meta = self.experiments.setdefault(experiment, {"rows": [], "analysis": {}})
        meta["rows"].append(
            {
                "experiment": experiment,
                "protocol": protocol,
                "method": method,
                "variant": variant,
                "axes": dict(axes or {}),
                "seed": seed,
                "job": name,
            }
        )
        return name

    def write(
        self,
        protocols: Mapping[str, Mapping[str, Any]] | None = None,
        analysis: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> Path:
        for name, meta in self.experiments.items():
            if protocols is not None:
                meta["protocols"] = {p: dict(o) for p, o in protocols.items()}
            meta["analysis"] = dict((analysis or {}).get(name, {}))
        write_manifest(self.root, self.experiments, self.jobs)
        return self.root


def write_manifest(
    root: Path, experiments: Mapping[str, Any], jobs: Mapping[str, Any], profile: str = "hand"
) -> None:
    """``manifest.json`` of a run directory."""
    (root / "manifest.json").write_text(
        json.dumps({"profile": profile, "experiments": experiments, "jobs": jobs, "runs": {}})
    )
