"""``dgaps host``: the host agent of one host of a run over several hosts (docs/how-to/several-hosts.md).

Core objects: ``add_arguments`` and ``main`` (checks the flags, reads the
run key, runs ``coordinator.hosts.host_agent.run_host_agent``).
"""

import logging
import sys
from pathlib import Path

from coordinator.errors import UserError
from protocol.constants import HOST_START_TIMEOUT


def add_arguments(p) -> None:
    p.add_argument("--run-id", required=True, help="the run's id, the same as dgaps run --run-id")
    p.add_argument("--name", required=True, help="this host's name, as in the hosts file")
    p.add_argument("--modules", required=True, metavar="IDS", help="the modules placed on this host, e.g. 0-7 or 0-2,5")
    p.add_argument("--connect", action="append", required=True, metavar="ENDPOINT",
                   help="this host's router, e.g. tcp/127.0.0.1:7447; repeatable")
    p.add_argument("--out", type=Path, required=True, metavar="DIR",
                   help="the run's output directory, the same path as dgaps run --out (a shared directory)")
    p.add_argument("--key-file", type=Path, metavar="FILE",
                   help="the run key (dgaps key FILE; mode 600); default: the DGAPS_RUN_KEY environment variable")
    p.add_argument("--zenoh-config", metavar="FILE",
                   help="zenoh JSON5 config file for the agent and its modules (default: clients of the router)")
    p.add_argument("--sign", action="store_true",
                   help="a signed run (dgaps run --sign): make each module's key here, keep it on this host and "
                        "hand out only its public key")
    p.add_argument("--start-timeout", type=float, default=HOST_START_TIMEOUT, metavar="SECONDS",
                   help=f"give up when dgaps run has not answered in this long (default: {HOST_START_TIMEOUT:g})")


def main(args) -> int:
    # Imported here: protocol.messages loads the compiled codec (numba), which --help does not need.
    from coordinator.hosts.host_agent import HostAgentConfig, run_host_agent
    from coordinator.hosts.hosts_file import parse_ids
    from protocol.key_file import key_from
    from protocol.keys import check_run_id
    from protocol.messages import HOST_NAME

    try:
        check_run_id(args.run_id)
        modules = parse_ids(args.modules)
        key = key_from(args.key_file)
    except ValueError as exc:
        raise UserError(str(exc)) from None
    if not HOST_NAME.fullmatch(args.name):
        raise UserError(f"--name {args.name!r} must be 1-32 of [0-9a-z_-], starting with a letter or digit")
    if key is None:
        raise UserError("no run key: give --key-file FILE or set DGAPS_RUN_KEY (the same key as dgaps run's)")
    if args.zenoh_config is not None and not Path(args.zenoh_config).is_file():
        raise UserError(f"--zenoh-config {args.zenoh_config}: no such file")
    if not args.start_timeout > 0:
        raise UserError(f"--start-timeout must be positive, got {args.start_timeout:g}")
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format=f"%(asctime)s host {args.name}: %(message)s")
    cfg = HostAgentConfig(run_id=args.run_id, host=args.name, modules=modules, out=args.out,
                          connect=tuple(args.connect), run_key=key, zenoh_config=args.zenoh_config,
                          start_timeout=args.start_timeout, sign=args.sign)
    try:
        return run_host_agent(cfg)
    except ConnectionError as exc:
        print(f"dgaps host: error: {exc}", file=sys.stderr)
        return 1
