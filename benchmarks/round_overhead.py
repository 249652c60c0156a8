"""Per-round wall time of HierFedCEA (30 facilities, real DP training + evaluation) vs stock FedAvg.

Both run through Flower's simulation engine (``flwr run``) on private loopback SuperLinks,
one after the other in this one invocation:

(a) this project's app: the default HierFedCEA run (30 facilities, DP-SGD local rounds,
    a closed-loop evaluation per facility per round), with this project's engine settings;
(b) ``benchmarks/noop_app``: Flower's stock ``FedAvg`` with no-op clients under Flower's
    default settings (poll interval 0.1 s, a train and an evaluate phase every round,
    2 CPUs per client).

Per-round time excludes start-up (Ray, first-round JIT and data generation): (a) is the mean
over rounds after the warm-up, from the run's own per-round timestamps; (b) is measured by
its ServerApp after one warm-up round. Prints both and, last, ``{"ratio": a / b, ...}``,
with (a)'s ``first_round_s`` (round 1's own duration, from the run's ``round_seconds``:
Ray workers importing the app, loading the compiled kernel, building every facility's
data), ``steady_round_s`` (the mean after the warm-up) and ``launch_to_first_round_s``
(from starting ``flwr run`` to the end of round 1: SuperLink, simulation engine, Ray).
The first-round bar is ``first_round_s <= 5 * steady_round_s``.

Usage: ``python benchmarks/round_overhead.py [--rounds 30] [--warmup 5]``
"""

from __future__ import annotations

import argparse
import json
import re
import tempfile
import time
from pathlib import Path

from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.launch import LocalSuperLink, flwr_run
from hierfedcea.results import read_rounds

ROOT = Path(__file__).resolve().parents[1]


def measure_ours(
    rounds: int, warmup: int, workdir: Path, extra: dict[str, object] | None = None
) -> dict[str, float]:
    cfg = with_overrides(
        RunConfig(),
        {"num-server-rounds": rounds, "output-dir": str(workdir / "ours"), **(extra or {})},
    )
    with LocalSuperLink(workdir / "home-ours") as link:
        launched = time.time()
        code = flwr_run(
            ROOT,
            superlink=link,
            run_config=to_run_config(cfg),
            num_supernodes=cfg.fleet.num_facilities,
            log_path=workdir / "ours.log",
            echo=False,
        )
    if code != 0:
        raise SystemExit(f"our run failed ({code}); see {workdir / 'ours.log'}")
    rounds_done = read_rounds(workdir / "ours")
    ends = [float(r["ended_at"]) for r in rounds_done]
    timed = len(ends) - 1 - warmup
    kept = rounds_done[warmup + 1 :]

    def mean(values: list[float]) -> float:
        return sum(values) / len(values) if values else float("nan")

    run_json = json.loads((workdir / "ours" / "run.json").read_text())
    return {
        "prepare_s": float(run_json.get("prepare_s", float("nan"))),
        "per_round_s": (ends[-1] - ends[warmup]) / timed,
        "first_round_s": float(rounds_done[0]["round_seconds"]),
        "launch_to_first_round_s": ends[0] - launched,
        "rounds_timed": timed,
        # where a round goes: the ServerApp's own phases, and the facilities' compute
        "configure_s": mean([float(r["timing"].get("configure_s", 0.0)) for r in kept]),
        "exchange_s": mean([float(r["timing"].get("exchange_s", 0.0)) for r in kept]),
        "aggregate_s": mean([float(r["timing"].get("aggregate_s", 0.0)) for r in kept]),
        "client_s_per_message": mean(
            [float(m.get("client-seconds", 0.0)) for r in kept for m in r["facilities"].values()]
        ),
    }


def measure_stock(rounds: int, workdir: Path) -> dict[str, float]:
    with LocalSuperLink(workdir / "home-stock") as link:
        code = flwr_run(
            ROOT / "benchmarks" / "noop_app",
            superlink=link,
            run_config={"num-server-rounds": rounds},
            num_supernodes=30,
            num_cpus_per_client=None,  # Flower's default
            log_path=workdir / "stock.log",
            echo=False,
        )
    text = (workdir / "stock.log").read_text()
    match = re.search(r"NOOP-BASELINE (\{.*\})", text)
    if code != 0 or match is None:
        raise SystemExit(f"stock run failed ({code}); see {workdir / 'stock.log'}")
    return dict(json.loads(match.group(1)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a run_config key of (a), for exploration (JSON value)",
    )
    parser.add_argument("--only-ours", action="store_true", help="skip (b)")
    args = parser.parse_args()
    extra = {k: json.loads(v) for k, v in (item.split("=", 1) for item in args.set)}
    with tempfile.TemporaryDirectory(prefix="round-overhead-") as tmp:
        work = Path(tmp)
        ours = measure_ours(args.rounds, args.warmup, work, extra)
        print(
            "(a) per round: configure {configure_s:.3f} s, exchange {exchange_s:.3f} s, "
            "aggregate {aggregate_s:.3f} s; facility compute {client_s_per_message:.4f} s "
            "per message".format(**ours)
        )
        print(
            "(a) preparation {prepare_s:.1f} s; first round {first_round_s:.2f} s (launch to its"
            " end {launch_to_first_round_s:.1f} s), steady {per_round_s:.3f} s/round".format(**ours)
        )
        first = {
            "first_round_s": ours["first_round_s"],
            "steady_round_s": ours["per_round_s"],
            "first_over_steady": ours["first_round_s"] / ours["per_round_s"],
            "launch_to_first_round_s": ours["launch_to_first_round_s"],
            "prepare_s": ours["prepare_s"],
        }
        if args.only_ours:
            print(
                json.dumps(
                    {"hierfedcea_s_per_round": ours["per_round_s"], **first, "overrides": extra}
                )
            )
            return
        stock = measure_stock(args.rounds, work)
    a, b = ours["per_round_s"], stock["per_round_s"]
    print(f"(a) HierFedCEA, 30 facilities, DP training + evaluation: {a * 1000:7.1f} ms/round")
    print(f"(b) stock FedAvg, no-op clients, Flower defaults:       {b * 1000:7.1f} ms/round")
    print(
        json.dumps(
            {"ratio": a / b, "hierfedcea_s_per_round": a, "stock_fedavg_s_per_round": b, **first}
        )
    )


if __name__ == "__main__":
    main()
