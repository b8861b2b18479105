"""``moldclean serve [--machine FILE] [--data-dir DIR] [--host H] [--port P] [--fresh-start]``."""
from __future__ import annotations

import argparse


def add_parser(sub) -> None:
    p = sub.add_parser("serve", help="run the REST service and the console "
                                     "(one process owns the bus)")
    p.add_argument("--machine", metavar="FILE", default=None,
                   help="machine config (default: the embedded simulator config)")
    p.add_argument("--data-dir", metavar="DIR", default=None,
                   help="SQLite database, plans and the generated token "
                        "(default: $MOLDCLEAN_DATA_DIR, [service] data_dir, "
                        "~/.local/share/moldclean)")
    p.add_argument("--host", default=None, help="bind address (default [service] host)")
    p.add_argument("--port", type=int, default=None, help="port (default [service] port)")
    p.add_argument("--fresh-start", action="store_true",
                   help="a database that is missing, empty or unreadable while plans exist: "
                        "move it and the plans to <data>/aside-<time>/ and start empty "
                        "(without this flag the service refuses to start)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..main import serve

    return serve(machine=args.machine, data_dir=args.data_dir, host=args.host, port=args.port,
                 fresh_start=args.fresh_start)
