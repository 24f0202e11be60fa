"""``minisim certs``: the lab CA and one certificate per identity, for Zenoh over mutual TLS with access control.

``minisim certs --out DIR`` writes ``DIR/ca.pem``, ``DIR/ca.key`` and ``DIR/<identity>.pem|.key`` for every identity
of services.common.secure.IDENTITIES. Run again with ``--identity NAME`` to add one: the existing CA signs it and
existing files are left alone (delete an identity's two files to reissue it; ``--overwrite`` makes a new CA).
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

from services.common.cli import Parser, fail, int_in, parse, run_cli
from services.common.secure import CA_NAME, IDENTITIES, SecureError, check_identity, make_certs

MAX_DAYS = 36_500


def _identity(value: str) -> str:
    try:
        check_identity(value)
    except SecureError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return value


def certs_parser(prog: str = "minisim certs") -> Parser:
    p = Parser(prog=prog, description="Make the lab CA and one certificate per identity (CN = identity) for "
                                      "Zenoh over mutual TLS with access control.")
    p.add_argument("--out", required=True, metavar="DIR", help="directory of the CA and certificates")
    p.add_argument("--host", action="append", default=[], metavar="H",
                   help="extra subjectAltName, an IP or a DNS name, repeatable (always: localhost, 127.0.0.1, ::1 "
                        "and this machine's hostname)")
    p.add_argument("--days", type=int_in(1, MAX_DAYS, "number of days"), default=825, metavar="N",
                   help="validity of the certificates (825)")
    p.add_argument("--identity", action="append", type=_identity, metavar="NAME",
                   help=f"only this identity, repeatable (default: all: {', '.join(IDENTITIES)})")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing CA and certificates (every identity must then be reissued)")
    return p


def main(argv: Sequence[str] | None = None, prog: str = "minisim certs") -> int:
    args = parse(certs_parser(prog), argv)

    def body() -> int:
        out = Path(args.out)
        ca = out / f"{CA_NAME}.pem"
        kept_ca = ca.exists() and not args.overwrite
        try:
            written = make_certs(out, hosts=args.host, days=args.days, identities=args.identity,
                                 overwrite=args.overwrite)
        except SecureError as exc:
            return fail(prog, str(exc))
        if kept_ca:
            print(f"using the existing CA {ca}")
        for path in written:
            print(f"wrote {path}")
        if not written:
            print(f"nothing to write: every identity asked for already has its certificate in {out}")
        return 0

    return run_cli(prog, body)
