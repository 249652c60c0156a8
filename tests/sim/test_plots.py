"""The figures draw the simulated data they claim to (read back from the matplotlib objects)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.figure import Figure

from hierfedcea.errors import ConfigError
from hierfedcea.sim import evaluate, make_fleet, oracle_policy, plots, simulate
from hierfedcea.sim.__main__ import main
from hierfedcea.sim.policies import ScaledPolicy, default_policy

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture
def figures(monkeypatch: pytest.MonkeyPatch) -> list[Figure]:
    """Every figure the plot functions save, kept for inspection."""
    saved: list[Figure] = []
    real = plots._save

    def keep(fig: Figure, path: str | Path) -> Path:
        saved.append(fig)
        return real(fig, path)

    monkeypatch.setattr(plots, "_save", keep)
    return saved


def _line(ax, label: str):  # type: ignore[no-untyped-def]
    (line,) = [ln for ln in ax.get_lines() if ln.get_label() == label]
    return line


def test_facility_day_draws_the_zones_simulated_traces(tmp_path: Path, figures) -> None:
    fac = make_fleet(30, "full", seed=0)[11]  # a greenhouse: vents and fog in the panels
    zone, days = 3, 0.25
    out = plots.plot_facility_day(
        fac, oracle_policy(fac), tmp_path / "day.png", days=days, zone=zone
    )
    assert out.read_bytes()[:8] == PNG
    (fig,) = figures
    ax_vpd, ax_t, ax_act, ax_pow = fig.axes[:4]
    ref = simulate([fac], [oracle_policy(fac)], days=days, seed=0, trace_every_s=60.0)
    assert ref.traces is not None
    hours = ref.traces.channel("t_s")[zone] / 3600.0
    assert hours[-1] == pytest.approx(days * 24.0, abs=1.0 / 60.0)
    bold = _line(ax_vpd, f"air VPD, zone {zone}")
    np.testing.assert_array_equal(bold.get_xdata(), hours)
    np.testing.assert_array_equal(bold.get_ydata(), ref.traces.channel("vpd")[zone])
    target = ref.traces.channel("target")[zone]
    np.testing.assert_array_equal(_line(ax_vpd, "target").get_ydata(), target)
    # the other zones in thin grey: every zone's trace is drawn once
    others = [ln for ln in ax_vpd.get_lines() if ln.get_label().startswith("_")]
    assert len(others) == fac.num_zones - 1
    for z, ln in zip([z for z in range(fac.num_zones) if z != zone], others, strict=True):
        np.testing.assert_array_equal(ln.get_ydata(), ref.traces.channel("vpd")[z])
    # the tolerance band is target +- the crop's tolerance
    (band,) = ax_vpd.collections
    path = band.get_paths()[0].vertices
    tol = fac.crop_params.vpd_tol_kpa
    assert path[:, 1].max() == pytest.approx((target + tol).max())
    assert path[:, 1].min() == pytest.approx((target - tol).min())
    # the title states the record's RMSE and in-band time
    rec = ref.records[0]
    assert f"RMSE {rec.rmse_vpd_kpa:.3f} kPa" in ax_vpd.get_title()
    assert f"in band {rec.time_in_band_pct:.0f} %" in ax_vpd.get_title()
    np.testing.assert_array_equal(
        _line(ax_t, "air T").get_ydata(), ref.traces.channel("t_air")[zone]
    )
    np.testing.assert_array_equal(
        _line(ax_act, "vents").get_ydata(), ref.traces.channel("y_vent")[zone]
    )
    np.testing.assert_array_equal(
        _line(ax_pow, "lamps").get_ydata(), ref.traces.channel("p_light")[zone]
    )
    with pytest.raises(ConfigError, match="zone"):
        plots.plot_facility_day(fac, oracle_policy(fac), tmp_path / "x.png", zone=10)


def test_gain_sensitivity_draws_each_facilitys_rmse_and_the_fleet_median(
    tmp_path: Path, figures
) -> None:
    facs = make_fleet(3, "full", seed=0)
    scales = (0.5, 1.0, 2.0)
    out = plots.plot_gain_sensitivity(facs, tmp_path / "s.png", scales=scales, days=0.25)
    assert out.read_bytes()[:8] == PNG
    (fig,) = figures
    (ax,) = fig.axes
    # independent recomputation: one evaluation per facility and scale
    rmse = np.array(
        [
            [
                evaluate(
                    [f], [ScaledPolicy.uniform(oracle_policy(f), s)], days=0.25, start_day=100
                )[0].rmse_vpd_kpa
                for f in facs
            ]
            for s in scales
        ]
    )
    lines = ax.get_lines()
    per_facility = [ln for ln in lines if ln.get_label().startswith("_child")][: len(facs)]
    for i, (f, ln) in enumerate(zip(facs, per_facility, strict=True)):
        np.testing.assert_array_equal(ln.get_xdata(), scales)
        np.testing.assert_allclose(ln.get_ydata(), rmse[:, i], rtol=1e-9)
        assert (ln.get_linestyle() == "--") == (f.facility_type == "greenhouse")
    median = _line(ax, "fleet median (oracle x scale)")
    np.testing.assert_allclose(median.get_ydata(), np.median(rmse, axis=1), rtol=1e-9)
    default = np.median(
        [evaluate([f], [default_policy(f)], days=0.25, start_day=100)[0].rmse_vpd_kpa for f in facs]
    )
    level = _line(ax, "fleet median, commissioning default")
    np.testing.assert_allclose(level.get_ydata(), [default, default], rtol=1e-9)
    assert ax.get_xscale() == ax.get_yscale() == "log"
    with pytest.raises(ConfigError, match="scales"):
        plots.plot_gain_sensitivity(facs, tmp_path / "t.png", scales=(1.0,))


def test_demo_prints_the_fleet_table_and_plots_the_chosen_facility(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], figures
) -> None:
    out = tmp_path / "demo.png"
    assert (
        main(["--out", str(out), "--num-facilities", "3", "--days", "0.25", "--facility", "2"]) == 0
    )
    assert out.read_bytes()[:8] == PNG
    text = capsys.readouterr().out
    assert "F02" in text
    assert "fleet RMSE" in text
    (fig,) = figures
    assert fig.axes[0].get_title().startswith("F02:")


@pytest.mark.parametrize("name", ["sim_facility_day.png", "sim_gain_sensitivity.png"])
def test_docs_figures_exist_and_are_small(name: str) -> None:
    path = Path(__file__).parents[2] / "docs" / "img" / name
    assert path.read_bytes()[:8] == PNG
    assert path.stat().st_size < 300_000
