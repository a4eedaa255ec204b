"""``luvd certs``: a CA, a certificate per party, and the router config that trusts them.

A multi-host rig runs its traffic through one router (:mod:`luvd.bus.router`)
over mutual TLS. Every party presents a certificate whose common name is
``<role>-<name>`` (``robot-arm1``, ``labeller-lab1``, ``daemon-bench1``...)
and the router's access control grants each common name what its role
needs, everything else being denied:

- the **daemon** answers capture queries, publishes pairs, live frames and
  its status, serves its retention window, and may read the whole rig;
- a **robot** may ask for captures on its own key only, and read its own
  pairs and labels;
- a **labeller** reads pairs and publishes labels (with their retention);
- the **store** reads pairs and labels and fetches the retained ones;
  every role asks only the retention caches of what it may read;
- **infer** reads live frames, pairs and labels, publishes predictions;
- a **viewer** reads everything and publishes nothing.

Zenoh denies silently: a refused put vanishes and a refused query gets no
reply. Because ``**`` never matches a verbatim ``@`` chunk, the retention
caches (``.../@adv/...``) and liveliness tokens (``@daemon``,
``@worker``) have rules of their own. The access-control block is made
from the same list of parties as the certificates, so the two cannot
drift apart; rerun with the new list to add a robot.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import json
import os
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from luvd import protocol
from luvd.commands import Subcommands
from luvd.errors import LuvdError

ROLES = ("daemon", "robot", "labeller", "store", "infer", "viewer")
#: Where the router listens when no --listen is given.
DEFAULT_PORT = 7447
DEFAULT_DAYS = 825  # the longest validity browsers and most TLS stacks still accept
#: A new CA's life: longer than any leaf, since the CA expiring takes every party down at once.
DEFAULT_CA_DAYS = 3650


#: The roles that fetch from the retention caches (pairs' and labels'); robots and the daemon never do.
CACHE_READERS = ("labeller", "store", "infer", "viewer")


class CertsError(LuvdError):
    """The certificates cannot be made as asked (a bad name, an existing CA key to keep)."""


@dataclass(frozen=True, slots=True)
class Party:
    """One certificate holder: its role and name give its common name, ``<role>-<name>``."""

    role: str
    name: str

    def __post_init__(self) -> None:
        if self.role not in (*ROLES, "router"):
            raise CertsError(f"unknown role {self.role!r}; roles are {', '.join(ROLES)} (and router)")
        try:
            protocol.validate_name(self.role, self.name)
        except LuvdError as exc:
            raise CertsError(str(exc)) from None

    @property
    def cn(self) -> str:
        return f"{self.role}-{self.name}"


# --------------------------------------------------------------------------
# Access control.


def _rule(rule_id: str, messages: Sequence[str], flows: Sequence[str], keys: Sequence[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "messages": list(messages),
        "flows": list(flows),
        "key_exprs": list(keys),
    }


def access_control(rig: str, parties: Iterable[Party]) -> dict[str, Any]:
    """The router's ``access_control`` block: deny by default, each party allowed its role's traffic.

    *Ingress* is what a party sends the router, *egress* what the router
    passes on to it: a party reads a key when puts (or replies) on it may
    leave the router towards it.
    """
    r = f"luv/{protocol.validate_name('rig', rig)}"

    def adv(key: str) -> str:
        return f"{key}/@adv/**"

    pairs, labels = f"{r}/pair/*/*", f"{r}/label/*/*"
    everything = [f"{r}/**", adv(f"{r}/**"), f"{r}/@daemon", f"{r}/@worker/**"]
    rules: list[dict[str, Any]] = [
        # Declaring interest carries no data, and every party's reads are
        # gated by what may leave the router towards it.
        _rule(
            "read-intents",
            ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            ["ingress", "egress"],
            everything,
        ),
        _rule("see-who-is-alive", ["liveliness_token", "reply"], ["egress"], [f"{r}/@daemon", f"{r}/@worker/**"]),
        # Advanced subscribers find publishers' caches by their tokens (declared
        # by the daemon and labellers only, below), and ask them. Each role
        # may ask only the caches of what it may read (robots: none), so no
        # party makes the daemon build replies the router would then drop.
        _rule("see-caches", ["liveliness_token"], ["egress"], [adv(f"{r}/**")]),
    ]
    shared = ["read-intents", "see-who-is-alive"]
    policies: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    for party in parties:
        p = party.cn
        own: list[dict[str, Any]]
        if party.role == "daemon":
            own = [
                _rule(f"{p}-publish", ["put"], ["ingress"], [pairs, f"{r}/live/*", f"{r}/status"]),
                # A cache replies on the sample's own key, not the @adv key it was asked on.
                # Each robot's requests come on its own key; the shared v1 key reaches the daemon from nobody.
                _rule(
                    f"{p}-serve", ["declare_queryable", "reply"], ["ingress"], [f"{r}/capture/**", pairs, adv(pairs)]
                ),
                _rule(f"{p}-asked", ["query"], ["egress"], [f"{r}/capture/*", adv(pairs)]),
                _rule(f"{p}-alive", ["liveliness_token"], ["ingress"], [f"{r}/@daemon", adv(pairs)]),
                _rule(f"{p}-retention", ["put"], ["ingress"], [adv(pairs)]),
                # The most trusted party may read the whole rig (tools that run as it watch its status).
                _rule(f"{p}-read", ["put", "reply"], ["egress"], [f"{r}/**", adv(f"{r}/**")]),
            ]
        elif party.role == "robot":
            own = [
                # Its own capture key only: the daemon refuses a body naming another robot.
                _rule(f"{p}-capture", ["query"], ["ingress"], [f"{r}/capture/{party.name}"]),
                _rule(f"{p}-answered", ["reply"], ["egress"], [f"{r}/capture/{party.name}"]),
                _rule(
                    f"{p}-own",
                    ["put"],
                    ["egress"],
                    [f"{r}/pair/{party.name}/*", f"{r}/label/{party.name}/*", f"{r}/status"],
                ),
            ]
        elif party.role == "labeller":
            own = [
                _rule(f"{p}-read", ["put", "reply"], ["egress"], [pairs, adv(pairs), labels, adv(labels)]),
                _rule(
                    f"{p}-publish",
                    ["put"],
                    ["ingress"],
                    [labels, adv(labels), f"{r}/worker/labeller/{party.name}/status"],
                ),
                _rule(f"{p}-serve", ["declare_queryable", "reply"], ["ingress"], [labels, adv(labels)]),
                _rule(f"{p}-asked", ["query"], ["egress"], [adv(labels)]),
                _rule(
                    f"{p}-alive", ["liveliness_token"], ["ingress"], [f"{r}/@worker/labeller/{party.name}", adv(labels)]
                ),
            ]
        elif party.role == "store":
            own = [
                _rule(
                    f"{p}-read", ["put", "reply"], ["egress"], [pairs, adv(pairs), labels, adv(labels), f"{r}/status"]
                ),
                _rule(f"{p}-publish", ["put"], ["ingress"], [f"{r}/worker/store/{party.name}/status"]),
                _rule(f"{p}-alive", ["liveliness_token"], ["ingress"], [f"{r}/@worker/store/{party.name}"]),
            ]
        elif party.role == "infer":
            own = [
                _rule(
                    f"{p}-read", ["put", "reply"], ["egress"], [f"{r}/live/*", pairs, adv(pairs), labels, adv(labels)]
                ),
                _rule(
                    f"{p}-publish",
                    ["put"],
                    ["ingress"],
                    [f"{r}/pred/*", f"{r}/pred/quality/*/*", f"{r}/worker/infer/{party.name}/status"],
                ),
                _rule(f"{p}-alive", ["liveliness_token"], ["ingress"], [f"{r}/@worker/infer/{party.name}"]),
            ]
        elif party.role == "viewer":
            own = [
                _rule(f"{p}-read", ["put", "reply"], ["egress"], [f"{r}/**", adv(f"{r}/**")]),
                _rule(f"{p}-alive", ["liveliness_token"], ["ingress"], [f"{r}/@worker/viewer/{party.name}"]),
            ]
        else:
            continue  # a router is the one enforcing
        if party.role in CACHE_READERS:
            own.append(_rule(f"{p}-find-caches", ["query"], ["ingress"], [adv(pairs), adv(labels)]))
        rules += own
        subjects.append({"id": p, "cert_common_names": [p]})
        policies.append(
            {
                "id": f"{p}-policy",
                "subjects": [p],
                "rules": [
                    *shared,
                    *(["see-caches"] if party.role in CACHE_READERS else []),
                    *(x["id"] for x in own),
                ],
            }
        )
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


def router_config(
    rig: str, listen: Sequence[str], ca: Path, cert: Path, key: Path, parties: Iterable[Party]
) -> dict[str, Any]:
    """The router's whole Zenoh config: mutual TLS on ``listen``, scouting off, access control."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {
                "tx": {"lease": 3000},
                "tls": {
                    "root_ca_certificate": str(ca),
                    "listen_certificate": str(cert),
                    "listen_private_key": str(key),
                    "enable_mtls": True,
                },
            },
            "shared_memory": {"enabled": False},
        },
        "access_control": access_control(rig, parties),
    }


# --------------------------------------------------------------------------
# Certificates.


def _name(cn: str) -> x509.Name:
    return x509.Name(
        [x509.NameAttribute(NameOID.ORGANIZATION_NAME, "luvd"), x509.NameAttribute(NameOID.COMMON_NAME, cn)]
    )


def _san(hosts: Iterable[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for host in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            out.append(x509.DNSName(host))
    return out


def make_ca(cn: str, days: int) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=days))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return key, cert


def make_leaf(
    ca_key: ec.EllipticCurvePrivateKey, ca: x509.Certificate, cn: str, *, hosts: Sequence[str] = (), days: int
) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A certificate for ``cn``, good for both ends of a TLS link; ``hosts`` are the names it serves under."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(min(now + dt.timedelta(days=days), ca.not_valid_after_utc))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False
        )
        .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
    )
    if hosts:
        builder = builder.add_extension(x509.SubjectAlternativeName(_san(hosts)), critical=False)
    return key, builder.sign(ca_key, hashes.SHA256())


def _write(path: Path, data: bytes, *, private: bool) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.unlink(missing_ok=True)  # a leftover keeps its own mode through O_TRUNC: never reuse one
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _load_ca(out: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate] | None:
    key_path, cert_path = out / "ca.key", out / "ca.pem"
    if not key_path.exists():
        if cert_path.exists():
            raise CertsError(
                f"{cert_path} is there but not its key {key_path}: put the key back to add parties, "
                "or use a new --out for a new CA (every certificate must then be replaced)"
            )
        return None
    if not cert_path.exists():
        raise CertsError(f"{key_path} is there but not {cert_path}: put the CA certificate back")
    try:
        key = serialization.load_pem_private_key(key_path.read_bytes(), password=None)
    except (ValueError, TypeError) as exc:
        raise CertsError(f"{key_path} is not a readable, unencrypted PEM key: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertsError(f"{key_path} is not the EC key luvd certs makes")
    return key, x509.load_pem_x509_certificate(cert_path.read_bytes())


@dataclass(frozen=True, slots=True)
class Issued:
    """What :func:`issue` wrote."""

    ca: Path
    router_config: Path
    files: dict[str, tuple[Path, Path]]  # common name -> (certificate, key)
    new_ca: bool
    ca_expires: dt.datetime
    #: The leaves end with the CA, sooner than --days asked.
    capped: bool


def _check(
    rig: str, router_hosts: Sequence[str], parties: Sequence[Party], listen: Sequence[str], days: int, ca_days: int
) -> None:
    """Every argument judged before a file is written: a refused run leaves ``out`` as it was."""
    try:
        protocol.validate_name("rig", rig)
    except LuvdError as exc:
        raise CertsError(f"--rig: {exc}") from None
    if not router_hosts:
        raise CertsError("give the router's address with --router-host (an IP or DNS name clients dial)")
    if days < 1 or ca_days < 1:
        raise CertsError(f"--days and --ca-days must be at least 1, got {days} and {ca_days}")
    if ca_days <= days:
        raise CertsError(
            f"--ca-days ({ca_days}) must be more than --days ({days}): a CA must outlive the certificates it signs"
        )
    cns = [party.cn for party in parties]
    if twice := sorted({cn for cn in cns if cns.count(cn) > 1}):
        raise CertsError(f"{', '.join(twice)} named more than once: name each party once")
    for endpoint in listen:
        if not endpoint.startswith("tls/"):
            raise CertsError(f"--listen {endpoint!r}: the router listens on TLS only, e.g. tls/0.0.0.0:{DEFAULT_PORT}")


def issue(
    out: Path,
    *,
    rig: str,
    router_hosts: Sequence[str],
    parties: Sequence[Party],
    listen: Sequence[str] | None = None,
    days: int = DEFAULT_DAYS,
    ca_days: int = DEFAULT_CA_DAYS,
    install_dir: Path | None = None,
) -> Issued:
    """Write the CA (kept if ``out`` has one), every party's certificate and key, and ``router.json5``.

    ``install_dir`` is where the files will lie on the router's host, for
    the paths in ``router.json5`` (default: ``out`` itself). A leaf never
    outlives its CA: with a kept CA near its end, leaves end with it, and
    :attr:`Issued.capped` says so.
    """
    _check(rig, router_hosts, parties, listen or (), days, ca_days)
    loaded = _load_ca(out) if out.exists() else None
    out.mkdir(parents=True, exist_ok=True)
    ca_key, ca = loaded if loaded is not None else make_ca(f"luvd CA ({rig})", ca_days)
    if loaded is None:
        _write(out / "ca.key", _key_pem(ca_key), private=True)
        _write(out / "ca.pem", ca.public_bytes(serialization.Encoding.PEM), private=False)
    files: dict[str, tuple[Path, Path]] = {}
    router = Party("router", rig)
    ends = ca.not_valid_after_utc
    capped = dt.datetime.now(dt.UTC) + dt.timedelta(days=days) > ends
    for party in (router, *parties):
        key, cert = make_leaf(ca_key, ca, party.cn, hosts=router_hosts if party is router else (), days=days)
        cert_path, key_path = out / f"{party.cn}.pem", out / f"{party.cn}.key"
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
        _write(key_path, _key_pem(key), private=True)
        files[party.cn] = (cert_path, key_path)
    endpoints = list(listen) if listen else [f"tls/{_bracket(router_hosts[0])}:{DEFAULT_PORT}"]
    where = install_dir if install_dir is not None else out.resolve()
    config = router_config(
        rig, endpoints, where / "ca.pem", where / f"{router.cn}.pem", where / f"{router.cn}.key", parties
    )
    config_path = out / "router.json5"
    made_with = " ".join(
        [
            "luvd certs --out DIR",
            f"--rig {rig}",
            *(f"--router-host {h}" for h in router_hosts),
            *(f"--listen {e}" for e in (listen or ())),
            f"--install-dir {where}",
            *(f"--{p.role} {p.name}" for p in parties),
        ]
    )
    header = (
        f"// The router of rig {rig!r}: mutual TLS and access control, made by\n//   {made_with}\n"
        f"// Run it with: luvd router --config {where / 'router.json5'}\n"
        "// Change the parties by running luvd certs again, not by hand: the rules follow the certificates.\n"
    )
    _write(config_path, (header + json.dumps(config, indent=2) + "\n").encode(), private=False)
    return Issued(out / "ca.pem", config_path, files, loaded is None, ends, capped)


def _bracket(host: str) -> str:
    return f"[{host}]" if ":" in host else host


# --------------------------------------------------------------------------
# Command line.


def add_command(sub: Subcommands) -> None:
    """Register ``luvd certs``."""
    p = sub.add_parser("certs", help="make a CA, per-party certificates and the router's TLS and access-control config")
    p.add_argument("--out", type=Path, required=True, help="directory for the files (an existing CA there is kept)")
    p.add_argument("--rig", required=True, help="the rig's name, as in its rig file")
    p.add_argument(
        "--router-host",
        action="append",
        default=[],
        required=True,
        help="an address clients dial the router at (repeatable; the first makes the listen endpoint)",
    )
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help=f"router listen endpoint (repeatable; default tls/<first router host>:{DEFAULT_PORT})",
    )
    for role in ROLES:
        p.add_argument(
            f"--{role}",
            action="append",
            default=[],
            metavar="NAME",
            help=f"a {role} to make a certificate for (repeatable)",
        )
    p.add_argument(
        "--days", type=int, default=DEFAULT_DAYS, help=f"each party's validity in days (default {DEFAULT_DAYS})"
    )
    p.add_argument(
        "--ca-days",
        type=int,
        default=DEFAULT_CA_DAYS,
        help=f"a new CA's validity in days, more than --days (default {DEFAULT_CA_DAYS}; a kept CA keeps its own)",
    )
    p.add_argument(
        "--install-dir",
        type=Path,
        default=None,
        help="where the files will lie on the router's host, for the paths in router.json5 (default: --out)",
    )
    p.set_defaults(run=run)


async def run(args: argparse.Namespace) -> int:
    parties = [Party(role, name) for role in ROLES for name in getattr(args, role)]
    if not parties:
        raise CertsError("name at least one party, e.g. --daemon bench1 --robot arm1 --labeller lab1")
    done = issue(
        args.out,
        rig=args.rig,
        router_hosts=args.router_host,
        parties=parties,
        listen=args.listen,
        days=args.days,
        ca_days=args.ca_days,
        install_dir=args.install_dir,
    )
    print(
        f"{'made' if done.new_ca else 'kept'} the CA: {done.ca} (its key, ca.key, signs new parties: keep it offline);"
        f" it expires {done.ca_expires:%Y-%m-%d}"
    )
    if done.capped:
        print(
            f"warning: the CA expires {done.ca_expires:%Y-%m-%d}, sooner than --days {args.days}: every certificate"
            " ends with it. Make a new CA (a new --out) and replace every party's files before then.",
            file=sys.stderr,
        )
    for cn, (cert, key) in done.files.items():
        print(f"  {cn}: {cert} {key}")
    print(f"router config: {done.router_config}")
    print(
        'each party\'s rig file: [zenoh] mode = "client", connect = ["tls/<router>:port"], and '
        "[zenoh.tls] root_ca = ca.pem, certificate = <cn>.pem, private_key = <cn>.key, mtls = true"
    )
    return 0
