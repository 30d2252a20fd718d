"""``rtmd opcua make-cert DIR`` and ``rtmd opcua add-user FILE NAME --role ROLE``: the OPC UA
server's certificate and users file (``docs/opcua.md``; the server itself runs in ``rtmd run``)."""
from __future__ import annotations

import argparse
import getpass
import sys
from pathlib import Path

__all__ = ["register", "run_make_cert", "run_add_user"]


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``opcua`` subcommand and its actions."""
    from rtmd.daemon.opcua_auth import CERT_VALID_DAYS, DEFAULT_APPLICATION_URI, ROLES

    p = sub.add_parser("opcua", help="OPC UA server credentials: certificate and users")
    s = p.add_subparsers(dest="opcua_cmd", metavar="ACTION", required=True)
    c = s.add_parser("make-cert", help="write a self-signed certificate DIR/cert.pem and key DIR/key.pem (0600)")
    c.add_argument("directory", type=Path, help="folder of the certificate and key (created)")
    c.add_argument("--uri", default=DEFAULT_APPLICATION_URI,
                   help="application URI in the certificate; must equal opcua.application_uri (default %(default)s)")
    c.add_argument("--host", action="append", default=None,
                   help="DNS name or IP address of the server (repeatable; default localhost and 127.0.0.1)")
    c.add_argument("--days", type=int, default=CERT_VALID_DAYS, help="validity, days (default %(default)s)")
    c.add_argument("--force", action="store_true", help="replace an existing certificate and key")
    c.set_defaults(func=run_make_cert)
    u = s.add_parser("add-user", help="add or replace a user of the users file (password asked, or from stdin)")
    u.add_argument("file", type=Path, help="users file (created with mode 0640)")
    u.add_argument("name", help="user name: letters, digits and ._-")
    u.add_argument("--role", required=True, choices=ROLES,
                   help="viewer reads; operator and engineer may also call methods")
    u.add_argument("--password-stdin", action="store_true", help="read the password from the first line of stdin")
    u.set_defaults(func=run_add_user)


def run_make_cert(args: argparse.Namespace) -> int:
    """Write the certificate and key; print their paths."""
    from rtmd.daemon.opcua_auth import make_certificate

    if args.days < 1:
        raise ValueError(f"--days {args.days}: at least 1")
    hosts = tuple(args.host) if args.host else ("localhost", "127.0.0.1")
    cert, key = make_certificate(args.directory, application_uri=args.uri, hosts=hosts, days=args.days,
                                 overwrite=args.force)
    print(f"certificate {cert}\nprivate key {key}\n(application URI {args.uri}; hosts {', '.join(hosts)})")
    return 0


def run_add_user(args: argparse.Namespace) -> int:
    """Hash the password (scrypt) and write the user into the file."""
    from rtmd.daemon.opcua_auth import add_user

    if args.password_stdin:
        password = sys.stdin.readline().rstrip("\r\n")
    else:
        password = getpass.getpass(f"password of {args.name}: ")
        if getpass.getpass("again: ") != password:
            raise ValueError("the two passwords differ; nothing written")
    replaced = add_user(args.file, args.name, args.role, password)
    print(f"{args.file}: {'replaced' if replaced else 'added'} {args.name} ({args.role})")
    return 0
