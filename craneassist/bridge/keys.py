"""Make the certificates of authenticated bridge nodes: a certificate authority (ca.pem) and,
for each role (sim, mixer, agent, operator), a certificate and its private key (<role>.pem,
<role>.key), for nodes started with --tls DIR.

Copy ca.pem and one role's two files to the machine that runs that role. The authority's
own private key is not kept: to add or replace a certificate, make a new set.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from craneassist.argtypes import positive_int


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="directory to write the certificates into (made if missing)",
    )
    parser.add_argument(
        "--days", type=positive_int, default=3650, help="validity of the certificates [days]"
    )
    parser.add_argument("--force", action="store_true", help="replace certificates already in DIR")


def run(args: argparse.Namespace) -> int:
    from craneassist.bridge.tls import make_keys

    written = make_keys(args.out, days=args.days, force=args.force)
    for path in written:
        print(path)
    return 0
