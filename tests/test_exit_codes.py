"""Exit codes tell the truth: refused configs, failed jobs and failed runs are non-zero.

None of these needs a SuperLink: a refused configuration is refused before one starts.
A real run whose ServerApp raises, and one that dies, are in
``tests/integration/test_kill_resume.py``.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.client_app import app as client_app
from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.errors import ConfigError, HierFedCEAError
from hierfedcea.experiments import cli
from hierfedcea.inprocess import InProcessGrid
from hierfedcea.launch import LocalSuperLink, main
from hierfedcea.results import read_final
from hierfedcea.server_app import run_jobs
from hierfedcea.strategies.hierfedcea import HierFedCEA

ROOT = Path(__file__).resolve().parents[1]

SMALL = {
    "num-facilities": 3,
    "num-server-rounds": 2,
    "fleet.data-days": 0.5,
    "eval.round-hours": 0.5,
    "eval.final-days": 0.05,
}


@pytest.mark.parametrize(
    ("overrides", "named"),
    [
        ("training.lr=inf", "training.lr must be a finite float. Found inf"),
        ("fleet.data-days=inf", "fleet.data-days must be a finite float"),
        ("training.local-steps=0", "training.local-steps must be >= 1"),
        ("aggregation.tau=2.0", "aggregation.tau must be"),
        ("no.such-key=1", "unknown keys ['no.such-key']"),
    ],
)
def test_the_launcher_refuses_a_bad_run_config_before_starting_anything(
    overrides, named, capsys, monkeypatch
):
    started = []
    monkeypatch.setattr(LocalSuperLink, "start", lambda self: started.append(self) or self)
    code = main(["flwr", "run", str(ROOT), "--stream", "--run-config", overrides])
    assert code == 2
    assert not started, "no SuperLink may start for a refused configuration"
    assert named in capsys.readouterr().err


def test_the_launcher_refuses_a_federation_of_the_wrong_size(capsys, monkeypatch):
    monkeypatch.setattr(LocalSuperLink, "start", lambda self: pytest.fail("started"))
    args = ["flwr", "run", str(ROOT), "--run-config", "num-facilities=3"]
    assert main([*args, "--federation-config", "num-supernodes=5"]) == 2
    assert "num-supernodes=5" in capsys.readouterr().err


def test_hydra_keys_are_named_as_typed_and_infinities_refused():
    from hydra import compose, initialize_config_dir

    from hierfedcea.config import from_hydra, register_hydra_configs

    register_hydra_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        bad = compose(config_name="config", overrides=["training.lr=inf"])
        steps = compose(config_name="config", overrides=["training.local_steps=0"])
    with pytest.raises(ConfigError, match=r"^training.lr must be a finite float"):
        from_hydra(bad)
    with pytest.raises(ConfigError, match=r"^training.local_steps must be >= 1"):
        from_hydra(steps)


def test_a_failed_job_makes_the_serverapp_raise_after_writing_its_outputs(tmp_path, monkeypatch):
    def broken(self, *args, **kwargs):
        raise RuntimeError("configure bug")

    monkeypatch.setattr(HierFedCEA, "configure_train", broken)
    cfg = with_overrides(RunConfig(), {**SMALL, "output-dir": str(tmp_path)})
    grid = InProcessGrid(client_app, 3, run_config=to_run_config(cfg))
    with pytest.raises(HierFedCEAError, match="1 of 1 jobs failed"):
        run_jobs(grid, cfg, echo=False)
    assert "configure bug" in read_final(tmp_path)["failed"]
    assert (tmp_path / "run.json").exists()


def test_hierfedcea_experiments_reports_jobs_that_are_not_done(tmp_path, monkeypatch):
    manifest = {"jobs": {"a": {"status": "done"}, "b": {"status": "failed: boom"}}}
    monkeypatch.setattr(cli, "execute", lambda *a, **k: manifest)
    raw = {
        "profile": "p",
        "output_dir": str(tmp_path),
        "summarize": False,
        "profiles": {"p": {"seeds": [0], "overrides": {}}},
        "experiments": {"table2": {"methods": ["fedavg"]}},
    }
    assert cli.run(raw)["failures"] == ["b: failed: boom"]

    def crash(*a, **k):
        raise HierFedCEAError("flwr-00: flwr run exited with code 1")

    monkeypatch.setattr(cli, "execute", crash)
    assert cli.run(raw)["failures"][0].startswith("flwr-00")
