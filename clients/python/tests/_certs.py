"""Certificates made at test time (``cryptography``): a CA, a server certificate for 127.0.0.1 and
localhost, a client certificate, an expired server certificate and an unrelated CA. Never committed."""

from __future__ import annotations

import datetime
import ipaddress
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Tuple

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

Key = ec.EllipticCurvePrivateKey


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _pem_key(key: Key) -> bytes:
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())


def _ca(cn: str) -> Tuple[x509.Certificate, Key]:
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(_name(cn))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(days=1))
        .not_valid_after(now + datetime.timedelta(days=30))
        .add_extension(x509.BasicConstraints(ca=True, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(True, False, False, False, False, True, True, False, False), critical=True
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    return cert, key


def _leaf(ca: Tuple[x509.Certificate, Key], cn: str, server: bool, expired: bool = False) -> Tuple[bytes, bytes]:
    ca_cert, ca_key = ca
    key = ec.generate_private_key(ec.SECP256R1())
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = (
        (now - datetime.timedelta(days=400), now - datetime.timedelta(days=300))
        if expired
        else (now - datetime.timedelta(days=1), now + datetime.timedelta(days=30))
    )
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(cn))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH if server else ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
    )
    if server:
        sans = [x509.IPAddress(ipaddress.ip_address("127.0.0.1")), x509.DNSName("localhost")]
        builder = builder.add_extension(x509.SubjectAlternativeName(sans), critical=False)
    cert = builder.sign(ca_key, hashes.SHA256())
    return cert.public_bytes(serialization.Encoding.PEM), _pem_key(key)


@dataclass
class Pki:
    dir: Path

    def path(self, name: str) -> Path:
        return self.dir / name

    def read(self, name: str) -> bytes:
        return self.path(name).read_bytes()

    def serve_args(self, expired: bool = False, client_ca: bool = False, tokens: Optional[str] = "tokens") -> list:
        """``wysiwyd serve`` flags for this PKI."""
        cert, key = ("expired.pem", "expired.key") if expired else ("server.pem", "server.key")
        args = ["--tls-cert", str(self.path(cert)), "--tls-key", str(self.path(key))]
        if client_ca:
            args += ["--tls-client-ca", str(self.path("ca.pem"))]
        if tokens:
            args += ["--auth-token-file", str(self.path(tokens))]
        return args


TOKEN = "py-test-token-1"


def make_pki(out: Path) -> Pki:
    ca = _ca("wysiwyd python test CA")
    other = _ca("another CA")
    files = {
        "ca.pem": ca[0].public_bytes(serialization.Encoding.PEM),
        "other-ca.pem": other[0].public_bytes(serialization.Encoding.PEM),
        "tokens": f"# the python tests' token\n\n{TOKEN}\n".encode(),
    }
    for name, (cn, server, expired) in {
        "server": ("127.0.0.1", True, False),
        "expired": ("127.0.0.1", True, True),
        "client": ("client", False, False),
    }.items():
        files[f"{name}.pem"], files[f"{name}.key"] = _leaf(ca, cn, server, expired)
    for name, data in files.items():
        (out / name).write_bytes(data)
    return Pki(out)
