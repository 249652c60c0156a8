"""The figures and the demo command write PNGs."""

from __future__ import annotations

from pathlib import Path

import pytest

from hierfedcea.errors import ConfigError
from hierfedcea.sim import make_fleet, oracle_policy
from hierfedcea.sim.__main__ import main
from hierfedcea.sim.plots import plot_facility_day, plot_gain_sensitivity

PNG = b"\x89PNG\r\n\x1a\n"


def test_plot_facility_day_writes_a_png(tmp_path: Path) -> None:
    fac = make_fleet(30, "full", seed=0)[11]  # a greenhouse: vents and fog in the panels
    out = plot_facility_day(fac, oracle_policy(fac), tmp_path / "day.png", days=0.25, zone=3)
    assert out.read_bytes()[:8] == PNG
    assert 20_000 < out.stat().st_size < 300_000
    with pytest.raises(ConfigError, match="zone"):
        plot_facility_day(fac, oracle_policy(fac), tmp_path / "x.png", zone=10)


def test_plot_gain_sensitivity_writes_a_png(tmp_path: Path) -> None:
    facs = make_fleet(3, "full", seed=0)
    out = plot_gain_sensitivity(facs, tmp_path / "s.png", scales=(0.5, 1.0, 2.0), days=0.25)
    assert out.read_bytes()[:8] == PNG
    assert out.stat().st_size < 300_000
    with pytest.raises(ConfigError, match="scales"):
        plot_gain_sensitivity(facs, tmp_path / "t.png", scales=(1.0,))


def test_demo_prints_the_fleet_table_and_writes_the_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "demo.png"
    assert main(["--out", str(out), "--num-facilities", "3", "--days", "0.25"]) == 0
    text = capsys.readouterr().out
    assert "F02" in text
    assert "fleet RMSE" in text
    assert out.read_bytes()[:8] == PNG


@pytest.mark.parametrize("name", ["sim_facility_day.png", "sim_gain_sensitivity.png"])
def test_docs_figures_exist_and_are_small(name: str) -> None:
    path = Path(__file__).parents[2] / "docs" / "img" / name
    assert path.read_bytes()[:8] == PNG
    assert path.stat().st_size < 300_000
