"""`usvlink certs --config fleet.yaml DIR`: a certificate authority and one certificate per bus identity.

The secured bus (``zenoh.tls``, docs/security.md) is mutual TLS: every process
shows a certificate signed by the fleet's CA, and its common name is who it
is to the access-control policy (usvlink.bus.access): each vessel, each
obstacle source in ``zenoh.tls.obstacle_sources``, the router and the operator
(`usvlink view`). This writes into DIR

    ca.pem                 the CA certificate: on every computer of the fleet
    ca.key                 the CA's private key: keep it off the boats (it mints identities)
    <identity>.pem/.key    one pair per identity: a boat gets only its own

Keys are ECDSA P-256, private keys PKCS#8 PEM written owner-only (0600).
Existing files are kept (an identity whose pair exists is skipped) unless
``--force``; a missing identity is signed by the existing CA, so adding a boat
to the config and running the command again issues only the new certificate.

The ``cryptography`` library is needed only here, not by the service:
``pip install 'usvlink[certs]'``.
"""
from __future__ import annotations

import datetime
import ipaddress
import os
import sys
from pathlib import Path
from typing import Sequence

from usvlink.config import ConfigError, load_fleet

CA_CERT, CA_KEY = "ca.pem", "ca.key"
INSTALL_HINT = "needs the cryptography library: pip install 'usvlink[certs]' (or pip install cryptography)"


class MissingCryptography(RuntimeError):
    pass


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:
        raise MissingCryptography(INSTALL_HINT) from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _write(path: Path, data: bytes, private: bool) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as f:
        if private:
            os.fchmod(f.fileno(), 0o600)
        f.write(data)


def _key_pem(key) -> bytes:
    _, _, serialization, *_ = _crypto()
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def make_ca(fleet: str, days: int):
    """(private key, certificate) of a new CA for ``fleet``."""
    x509, hashes, _, ec, _, NameOID = _crypto()
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "usvlink"),
                      x509.NameAttribute(NameOID.COMMON_NAME, f"usvlink {fleet} CA")])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name).public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=False, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=True,
                                         crl_sign=True, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
            .sign(key, hashes.SHA256()))
    return key, cert


def make_identity(ca_key, ca_cert, identity: str, days: int, hosts: Sequence[str] = ()):
    """(private key, certificate) for one bus identity: CN ``identity``, usable as TLS client and server
    (a Zenoh peer is both). ``hosts``: extra subject names (DNS names or IP addresses) to put in the
    certificate, for a deployment that verifies the name it connects to."""
    x509, hashes, _, ec, EKU, NameOID = _crypto()
    key = ec.generate_private_key(ec.SECP256R1())
    sans: list = [x509.DNSName(identity)]
    for h in hosts:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            sans.append(x509.DNSName(h))
    now = datetime.datetime.now(datetime.timezone.utc)
    not_after = min(now + datetime.timedelta(days=days), ca_cert.not_valid_after_utc)
    cert = (x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.ORGANIZATION_NAME, "usvlink"),
                                     x509.NameAttribute(NameOID.COMMON_NAME, identity)]))
            .issuer_name(ca_cert.subject).public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5)).not_valid_after(not_after)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=False, key_encipherment=False,
                                         data_encipherment=False, key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([EKU.SERVER_AUTH, EKU.CLIENT_AUTH]), critical=False)
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256()))
    return key, cert


def _load_ca(out: Path):
    x509, _, serialization, *_ = _crypto()
    try:
        cert = x509.load_pem_x509_certificate((out / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((out / CA_KEY).read_bytes(), password=None)
    except (OSError, ValueError) as e:
        raise ConfigError("DIR", f"{out / CA_CERT} exists but the CA cannot be read with {out / CA_KEY}: {e}") from None
    return key, cert


def write_certs(identities: Sequence[str], fleet: str, out: Path, days: int = 1825, ca_days: int = 3650,
                force: bool = False, hosts: Sequence[str] = ()) -> list[str]:
    """Make (or complete) DIR for ``identities``; returns the file names written."""
    _, _, serialization, *_ = _crypto()
    out.mkdir(parents=True, exist_ok=True)
    written = []
    if force or not (out / CA_CERT).exists():
        ca_key, ca_cert = make_ca(fleet, ca_days)
        _write(out / CA_KEY, _key_pem(ca_key), private=True)
        _write(out / CA_CERT, ca_cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [CA_CERT, CA_KEY]
        force = True  # a new CA: every identity's certificate is re-issued under it
    else:
        ca_key, ca_cert = _load_ca(out)
    for name in identities:
        cert_path, key_path = out / f"{name}.pem", out / f"{name}.key"
        if not force and cert_path.exists() and key_path.exists():
            continue
        key, cert = make_identity(ca_key, ca_cert, name, days, hosts)
        _write(key_path, _key_pem(key), private=True)
        _write(cert_path, cert.public_bytes(serialization.Encoding.PEM), private=False)
        written += [cert_path.name, key_path.name]
    return written


def main(args) -> int:
    from usvlink.bus.access import identities

    for flag, v, hi in (("--days", args.days, 36_500), ("--ca-days", args.ca_days, 36_500)):
        if not 1 <= v <= hi:
            raise ConfigError(flag, f"must be between 1 and {hi}, got {v}")
    cfg = load_fleet(args.config)
    try:
        _crypto()  # before anything is written: say how to install it
    except MissingCryptography as e:
        print(f"usvlink certs: {e}", file=sys.stderr)
        return 2
    out = Path(args.dir)
    if out.exists() and not out.is_dir():
        raise ConfigError("DIR", f"{out} exists and is not a folder")
    names = identities(cfg)
    written = write_certs(names, cfg.fleet, out, days=args.days, ca_days=args.ca_days, force=args.force,
                          hosts=args.host or ())
    kept = sorted(set(names) - {w.rsplit(".", 1)[0] for w in written})
    print(f"usvlink certs: {out}: wrote {', '.join(written) or 'nothing'}"
          f"{'; kept ' + ', '.join(kept) if kept else ''}", file=sys.stderr)
    print(f"usvlink certs: give every computer {CA_CERT} and only its own <identity>.pem/.key "
          f"(identities: {', '.join(names)}); keep {CA_KEY} off the boats. Set zenoh.tls.certs_dir to where "
          f"they are (docs/security.md)", file=sys.stderr)
    return 0
