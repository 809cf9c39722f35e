"""`pcn serve`: the explorer server's subcommand, registered through the pcn.commands entry point."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from agent.store import DEFAULT_STORE

REPO_ROOT = Path(__file__).resolve().parent.parent


def register_serve(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "serve",
        help="serve the dashboard and API for a folder of checkpoints",
        description="Start the explorer server: REST API, rollout websocket and the dashboard.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--host", default="127.0.0.1", help="interface to bind (non-loopback needs --token)")
    p.add_argument("--port", type=int, default=8000)
    p.add_argument("--checkpoints", type=Path, default=Path("checkpoints"), help="folder of checkpoint folders")
    p.add_argument("--store", type=Path, default=DEFAULT_STORE, help="run store to read runs from")
    p.add_argument("--token", help="bearer token required on mutating endpoints and the websocket")
    p.add_argument(
        "--baselines",
        type=Path,
        default=REPO_ROOT / "docs" / "results" / "data",
        help="folder of `pcn compare` results shown as baseline fronts",
    )
    p.add_argument(
        "--viser-port",
        type=int,
        default=8080,
        help="port of the viser 3-D view started beside the server (loopback hosts only)",
    )
    p.add_argument("--no-viser", action="store_true", help="do not start the 3-D view")
    limits = p.add_argument_group("limits")
    limits.add_argument("--max-rollouts", type=int, default=4, help="rollouts at once (past it: busy)")
    limits.add_argument("--max-training-runs", type=int, default=2, help="training runs started here at once")
    limits.add_argument("--max-horizon", type=int, default=2000, help="largest desired horizon a command may ask")
    limits.add_argument("--max-rollout-steps", type=int, default=5000, help="most environment steps of one rollout")
    limits.add_argument(
        "--max-rollout-seconds",
        type=float,
        default=300.0,
        help="longest wall time of one streamed rollout, however slowly it is paced (then it is truncated)",
    )
    limits.add_argument(
        "--send-timeout-seconds",
        type=float,
        default=10.0,
        help="a websocket client that takes no message for this long is dropped and its rollout stopped",
    )
    p.set_defaults(handler=run_serve)


def run_serve(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from server.app import create_app
    from server.settings import InsecureBindingError, Settings

    try:
        settings = Settings(
            host=args.host,
            port=args.port,
            checkpoints_dir=args.checkpoints,
            store_path=args.store,
            token=args.token,
            baselines_dir=args.baselines,
            max_concurrent_rollouts=args.max_rollouts,
            max_training_runs=args.max_training_runs,
            max_horizon=args.max_horizon,
            max_rollout_steps=args.max_rollout_steps,
            max_rollout_seconds=args.max_rollout_seconds,
            send_timeout_seconds=args.send_timeout_seconds,
            viser_port=None if args.no_viser else args.viser_port,
        )
        settings.check_binding()
    except (InsecureBindingError, ValidationError) as exc:
        sys.stderr.write(f"pcn serve: error: {exc}\n")
        return 2
    # No per-message deflate: the messages are small JSON or JPEG, and compressing each one cost
    # more server time than it saves on a local connection.
    uvicorn.run(create_app(settings), host=args.host, port=args.port, log_level="info", ws_per_message_deflate=False)
    return 0
