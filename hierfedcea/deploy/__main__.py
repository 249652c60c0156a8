"""``python -m hierfedcea.deploy``: run the app on a loopback deployment (TLS, node auth)."""

from __future__ import annotations

import argparse
import shlex
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

from hierfedcea.config import RunConfig, to_run_config, with_overrides
from hierfedcea.deploy.local import LocalDeployment
from hierfedcea.errors import ConfigError

APP_DIR = Path(__file__).resolve().parents[2]


def _overrides(items: Sequence[str]) -> dict[str, object]:
    from flwr.common.config import parse_config_args

    return dict(parse_config_args(list(items) or None))


def main(argv: Sequence[str] | None = None) -> int:
    """Start a SuperLink and ``--nodes`` SuperNodes, run the app, stop everything."""
    parser = argparse.ArgumentParser(prog="python -m hierfedcea.deploy", description=__doc__)
    parser.add_argument("--nodes", type=int, default=3, help="SuperNodes (facilities)")
    parser.add_argument("--dir", type=Path, default=None, help="working directory (kept)")
    parser.add_argument("--insecure", action="store_true", help="no TLS, no node auth")
    parser.add_argument(
        "--cold", action="store_true", help="Flower's fresh ClientApp process per message"
    )
    parser.add_argument(
        "--run-config",
        "-c",
        action="append",
        default=[],
        help='run-config overrides, as for flwr run ("key=value ...")',
    )
    args = parser.parse_args(argv)
    workdir = args.dir or Path(tempfile.mkdtemp(prefix="hierfedcea-deploy-"))
    try:
        overrides = _overrides(args.run_config)
        cfg = with_overrides(
            RunConfig(),
            {
                "num-facilities": args.nodes,
                "output-dir": str((workdir / "outputs").resolve()),
                "engine.pull-interval": 0.2,
                **overrides,
            },
        )
    except (ConfigError, ValueError) as err:
        print(f"hierfedcea.deploy: refused before starting: {err}", file=sys.stderr)
        return 2
    if cfg.fleet.num_facilities != args.nodes:
        print("hierfedcea.deploy: num-facilities must equal --nodes", file=sys.stderr)
        return 2
    deployment = LocalDeployment(workdir, args.nodes, tls=not args.insecure, warm=not args.cold)
    print(f"hierfedcea.deploy: {args.nodes} SuperNodes in {workdir}", flush=True)
    with deployment:
        print(
            f"hierfedcea.deploy: SuperLink 127.0.0.1:{deployment.port} "
            f"({'TLS + SuperNode auth' if deployment.tls else 'insecure'}); running: "
            + shlex.join(f"{k}={v}" for k, v in sorted(overrides.items())),
            flush=True,
        )
        return deployment.run(APP_DIR, to_run_config(cfg), log_path=workdir / "flwr-run.log")


if __name__ == "__main__":
    raise SystemExit(main())
