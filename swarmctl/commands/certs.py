"""`swarmctl certs`: the swarm's TLS certificates (a CA and one certificate per identity/host).

    swarmctl certs init DIR                       a new CA (ca.pem, ca.key)
    swarmctl certs issue DIR IDENTITY --host H..  one certificate (IDENTITY.pem, IDENTITY.key)
    swarmctl certs swarm DIR --agents N --host H  CA if missing + gcs, operator, router, agent-1..N
    swarmctl certs check DIR IDENTITY             is it usable: key, CA, validity, name

Distribute ca.pem to every host and IDENTITY.pem + IDENTITY.key only to the host that runs the
identity; keep ca.key where certificates are issued (docs/security.md).
"""

from __future__ import annotations

import argparse


def configure(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="certs_command", metavar="ACTION", required=True)
    p = sub.add_parser("init", help="create the swarm's certificate authority")
    p.add_argument("dir", help="certificate directory (created, mode 0700)")
    p.add_argument("--name", help="the CA's common name (default: swarmctl CA <random>)")
    p.add_argument("--days", type=int, default=3650, help="validity, days (default 3650)")
    p.add_argument("--force", action="store_true", help="replace an existing CA")

    def hosts(q: argparse.ArgumentParser) -> None:
        q.add_argument("--host", action="append", dest="hosts", metavar="HOST",
                       help="DNS name or IP address the identity listens on / is dialled at "
                            "(repeatable; default localhost and 127.0.0.1)")
        q.add_argument("--days", type=int, default=365, help="validity, days (default 365)")
        q.add_argument("--force", action="store_true", help="re-issue existing certificates")

    p = sub.add_parser("issue", help="issue one identity's certificate")
    p.add_argument("dir")
    p.add_argument("identity", help="gcs, operator, router or agent-<i>")
    hosts(p)
    p = sub.add_parser("swarm", help="the CA (if missing) and every identity of a swarm")
    p.add_argument("dir")
    p.add_argument("--agents", type=int, required=True, help="number of agents (ids 1..N)")
    hosts(p)
    p = sub.add_parser("check", help="check one identity's files (key, CA, validity, name)")
    p.add_argument("dir")
    p.add_argument("identity")
    p.add_argument("--ca", help="the CA certificate to check against (default DIR/ca.pem)")


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from swarmctl.bus import tls
    from swarmctl.bus.policy import GCS, OPERATOR, ROUTER, agent_identity

    d = Path(args.dir)
    hosts = tuple(getattr(args, "hosts", None) or tls.DEFAULT_HOSTS)
    if args.certs_command == "init":
        print(f"CA: {tls.create_ca(d, args.name, args.days, overwrite=args.force)}")
    elif args.certs_command == "issue":
        f = tls.issue(d, args.identity, hosts, args.days, overwrite=args.force)
        print(f"{args.identity}: {f.certificate} {f.private_key} (hosts {', '.join(hosts)})")
    elif args.certs_command == "swarm":
        if args.agents < 1:
            from swarmctl.bus.errors import SecurityError

            raise SecurityError("--agents must be >= 1")
        if not (d / "ca.pem").exists():
            print(f"CA: {tls.create_ca(d)}")
        names = [GCS, OPERATOR, ROUTER] + [agent_identity(i) for i in range(1, args.agents + 1)]
        for name in names:
            tls.issue(d, name, hosts, args.days, overwrite=args.force)
        print(f"{len(names)} certificates in {d} (hosts {', '.join(hosts)}): "
              f"{', '.join(names[:5])}{', ...' if len(names) > 5 else ''}")
    else:
        f = tls.load_tls(d, args.identity, args.ca)
        s = tls.certificate_summary(f.certificate)
        print(f"ok: {args.identity}: valid until {s['not_after']}, hosts {', '.join(s['hosts'])}, "
              f"issuer {s['issuer']}")
    return 0
