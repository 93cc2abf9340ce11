"""``skyrail certs DIR --shot SHOT``: a certificate authority and a key and certificate per identity of a secured studio.

Files: ``DIR/ca.pem`` (the CA's certificate, which every process trusts), ``DIR/ca.key`` (the
CA's key, to sign more later; keep it off the flying machines), and ``DIR/NAME.pem``,
``DIR/NAME.key`` per identity (:func:`protocol.acl.identities`: router, coordinator, scene,
operator, observer and one per drone). The common name of each certificate is its identity,
which is what the router's access control matches. Keys are ECDSA P-256 in PKCS#8 PEM, mode
0600; certificates are valid for ``--days`` (default 365). The router's certificate names
``localhost``, ``127.0.0.1`` and every ``--host``, which clients check (``verify_name_on_connect``);
the others name their identity. Every certificate may serve as client and as server (a peer is both).

``--identity NAME`` (repeatable) reissues only those identities with the CA already in DIR
(rotation of one key); without it every identity and a new CA are made, and files already in
DIR are replaced only with ``--force``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import ipaddress
import os
import sys
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from protocol.acl import identities
from protocol.keys import check_name
from protocol.shell import EXIT_BAD_INPUT, EXIT_FAILED
from protocol.shot import ShotError, resolve_shot

__all__ = ["add_arguments", "issue", "make_ca", "make_studio", "run"]

CA_NAME = "skyrail studio CA"
ROUTER_NAMES = ("localhost", "127.0.0.1")


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def _key_usage(*, ca: bool) -> x509.KeyUsage:
    return x509.KeyUsage(digital_signature=True, key_cert_sign=ca, crl_sign=ca, content_commitment=False,
                         key_encipherment=False, data_encipherment=False, key_agreement=False,
                         encipher_only=False, decipher_only=False)


def _write(path: Path, data: bytes, private: bool) -> None:
    tmp = path.with_name(path.name + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    os.chmod(tmp, 0o600 if private else 0o644)
    os.replace(tmp, path)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def make_ca(days: int = 3650) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A new self-signed CA key and certificate (``CA_NAME``), valid for `days`."""
    key = _key()
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, CA_NAME)])
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(_key_usage(ca=True), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def _san(names: list[str]) -> x509.SubjectAlternativeName:
    out: list[x509.GeneralName] = []
    for n in dict.fromkeys(names):
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            out.append(x509.DNSName(n))
    return x509.SubjectAlternativeName(out)


def issue(ca_key: ec.EllipticCurvePrivateKey, ca_cert: x509.Certificate, identity: str, names: list[str],
          days: int = 365) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """A key and a certificate for `identity` (its common name) signed by the CA, naming `names` (DNS names or IPs)."""
    key = _key()
    now = dt.datetime.now(dt.UTC)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - dt.timedelta(minutes=5)).not_valid_after(now + dt.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(_key_usage(ca=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
            .add_extension(_san(names), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _names_of(identity: str, hosts: list[str]) -> list[str]:
    return [*ROUTER_NAMES, *hosts] if identity == "router" else [identity]


def make_studio(out: Path, shot, *, hosts: list[str] | None = None, only: list[str] | None = None,
                force: bool = False, days: int = 365) -> list[str]:
    """Write the CA (unless `only`) and the identities of `shot` (or `only` those) into `out`; the identities written.

    ValueError (one line) for an unknown identity, a missing CA with `only`, or files already
    there without `force`.
    """
    out = Path(out)
    hosts = [check_name(h, "--host") for h in (hosts or [])]
    every = identities(shot)
    if only:
        unknown = [n for n in only if n not in every]
        if unknown:
            raise ValueError(f"--identity: {', '.join(unknown)} not an identity of this shot ({', '.join(every)})")
        try:
            ca_key = serialization.load_pem_private_key((out / "ca.key").read_bytes(), password=None)
            ca_cert = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
        except FileNotFoundError as exc:
            raise ValueError(f"--identity: reissuing needs the CA in {out} ({Path(exc.filename).name} is missing)") from None
        if not isinstance(ca_key, ec.EllipticCurvePrivateKey):
            raise ValueError(f"{out / 'ca.key'}: not an EC key made by skyrail certs")
        todo = list(only)
    else:
        existing = [p.name for p in sorted(out.glob("*.pem"))] if out.exists() else []
        if existing and not force:
            raise ValueError(f"{out} already holds certificates ({', '.join(existing[:3])}...); --force replaces them all "
                             "(a new CA: every process needs its new files), --identity NAME reissues one")
        out.mkdir(parents=True, exist_ok=True)
        ca_key, ca_cert = make_ca()
        _write(out / "ca.key", _key_pem(ca_key), private=True)
        _write(out / "ca.pem", ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
        todo = every
    for name in todo:
        key, cert = issue(ca_key, ca_cert, name, _names_of(name, hosts), days=days)
        _write(out / f"{name}.key", _key_pem(key), private=True)
        _write(out / f"{name}.pem", cert.public_bytes(serialization.Encoding.PEM), private=False)
    return todo


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("dir", metavar="DIR", help="where to write ca.pem and NAME.pem/NAME.key per identity")
    parser.add_argument("--shot", required=True, help="the shot (file or shipped name) whose drones get an identity each")
    parser.add_argument("--host", action="append", default=[], metavar="NAME",
                        help="a host name or address the router's certificate names besides localhost and 127.0.0.1; repeatable")
    parser.add_argument("--identity", action="append", default=None, metavar="NAME",
                        help="reissue only this identity with the CA already in DIR (rotation); repeatable")
    parser.add_argument("--days", type=int, default=365, help="validity of the identities' certificates (default 365)")
    parser.add_argument("--force", action="store_true", help="replace the certificates already in DIR (a new CA)")
    return parser


def run(args: argparse.Namespace) -> int:
    try:
        if args.days < 1:
            raise ValueError(f"--days: must be >= 1, got {args.days}")
        shot = resolve_shot(args.shot)
        written = make_studio(Path(args.dir), shot, hosts=args.host, only=args.identity, force=args.force, days=args.days)
    except (ValueError, ShotError) as exc:
        print(f"skyrail certs: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"skyrail certs: {exc}", file=sys.stderr)
        return EXIT_FAILED
    what = "reissued" if args.identity else "a new CA and"
    print(f"skyrail certs: {what} {len(written)} identit{'y' if len(written) == 1 else 'ies'} in {args.dir}: {', '.join(written)}")
    return 0
