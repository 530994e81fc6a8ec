"""``veg certs make DIR``: a certificate authority and one certificate per role, for a bus where only
authenticated processes join (mutual TLS) and each role may do only its part (:mod:`common.security`).

Keys are ECDSA P-256, certificates X.509 signed by the CA, made with the ``cryptography`` package
(no openssl). Each certificate's common name is its role (``controller``, ``sim``, ...): the
router's access control tells the roles apart by it. ``ca.key`` signs new certificates: keep it off
the hosts that run services.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import os
from pathlib import Path

from common.config import parse
from common.security import ROLES

DAYS = 365


def _name(cn: str):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _write(folder: Path, stem: str, key, cert) -> None:
    from cryptography.hazmat.primitives import serialization

    key_path = folder / f"{stem}.key"
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()))
    os.chmod(key_path, 0o600)
    (folder / f"{stem}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _sans(hosts: list[str]):
    from cryptography import x509

    out: list = []
    for h in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            out.append(x509.DNSName(h))
    return out


def make(folder: str | Path, roles: list[str] | tuple[str, ...] = ROLES, hosts: list[str] | tuple[str, ...] = ("localhost", "127.0.0.1"),
         days: int = DAYS) -> Path:
    """Write ``ca.pem``/``ca.key`` and ``<role>.pem``/``<role>.key`` for each role into ``folder``
    (made if missing; an existing CA there is reused, so roles can be added). Each certificate
    names ``hosts`` (the names and addresses the router is reached at) and serves as client and
    server. Returns the folder."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID

    unknown = sorted(set(roles) - set(ROLES))
    if unknown:
        raise ValueError(f"unknown role(s) {', '.join(unknown)}; roles: {', '.join(ROLES)}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)
    if (folder / "ca.pem").is_file() and (folder / "ca.key").is_file():
        ca_key = serialization.load_pem_private_key((folder / "ca.key").read_bytes(), password=None)
        ca = x509.load_pem_x509_certificate((folder / "ca.pem").read_bytes())
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        ca = (x509.CertificateBuilder().subject_name(_name("veg CA")).issuer_name(_name("veg CA")).public_key(ca_key.public_key())
              .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
              .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
              .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True, content_commitment=False,
                                           key_encipherment=False, data_encipherment=False, key_agreement=False,
                                           encipher_only=False, decipher_only=False), critical=True)
              .sign(ca_key, hashes.SHA256()))
        _write(folder, "ca", ca_key, ca)
    for role in roles:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder().subject_name(_name(role)).issuer_name(ca.subject).public_key(key.public_key())
                .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
                .add_extension(x509.SubjectAlternativeName(_sans(list(hosts))), critical=False)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]), critical=False)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .sign(ca_key, hashes.SHA256()))
        _write(folder, role, key, cert)
    return folder


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="veg certs", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="action", required=True)
    mk = sub.add_parser("make", help="write a CA and one certificate per role into DIR")
    mk.add_argument("dir")
    mk.add_argument("--roles", default=",".join(ROLES), help=f"comma-separated roles (default: all: {','.join(ROLES)})")
    mk.add_argument("--hosts", default="localhost,127.0.0.1", help="the names and addresses the router is reached at (comma-separated)")
    mk.add_argument("--days", type=int, default=DAYS, help="validity")

    def build(a) -> tuple[list[str], list[str]]:
        roles = [r.strip() for r in a.roles.split(",") if r.strip()]
        hosts = [h.strip() for h in a.hosts.split(",") if h.strip()]
        unknown = sorted(set(roles) - set(ROLES))
        if unknown or not roles:
            raise ValueError(f"--roles: unknown {', '.join(unknown) or '(none given)'}; roles: {', '.join(ROLES)}")
        if not hosts or not 1 <= a.days <= 3650:
            raise ValueError("--hosts: name at least one; --days: 1 to 3650")
        return roles, hosts

    args, (roles, hosts) = parse(parser, argv, build)
    folder = make(args.dir, roles, hosts, args.days)
    print(f"wrote {folder}/ca.pem and certificates for {', '.join(roles)} (valid {args.days} days, hosts {', '.join(hosts)}); "
          f"keep {folder}/ca.key off the service hosts")
    return 0
