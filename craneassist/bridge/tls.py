"""Authenticated bridge nodes: certificates per role, mutual TLS, access control by role.

:func:`make_keys` writes a certificate authority and one certificate per role
(:data:`ROLES`) with the ``cryptography`` package. A node started with ``--tls DIR`` presents
its role's certificate on every link and accepts only peers whose certificate the same CA
signed (:func:`tls_settings`, from the editable data file ``data/tls.json5``), and zenoh's
access control, default deny, decides by the peer certificate's common name what the peer
may publish (``data/acl.json5``, or a file of the user's).

Only the standard library is imported at module level.
"""

from __future__ import annotations

import json
import logging
import string
from importlib.resources import files
from pathlib import Path

from craneassist.bridge.config import ROLES
from craneassist.errors import InvalidInput, MissingExtra

log = logging.getLogger(__name__)

__all__ = [
    "DAYS",
    "ROLES",
    "acl_settings",
    "check_tls_dir",
    "data_file",
    "make_keys",
    "tls_settings",
]
#: how long the certificates are valid [days]
DAYS = 3650


def _key_usage(x509, ca: bool):
    """A certificate's key usage: signing, and for the CA signing certificates and CRLs."""
    return x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=ca,
        crl_sign=ca,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )


def data_file(name: str) -> Path:
    """A data file shipped with the bridge (``tls.json5``, ``acl.json5``)."""
    return Path(str(files("craneassist.bridge").joinpath("data").joinpath(name)))


DEFAULT_ACL = "acl.json5"
DEFAULT_TLS = "tls.json5"


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError as exc:
        raise MissingExtra("cryptography", "bridge") from exc
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def make_keys(
    out: str | Path, days: int = DAYS, force: bool = False, ca_name: str = "craneassist bridge CA"
) -> list[Path]:
    """Write ``ca.pem`` and ``<role>.pem`` / ``<role>.key`` for every role of :data:`ROLES`
    into directory ``out`` (made if missing); returns the files written.

    Keys are ECDSA P-256; each role's certificate has the role as its common name, is valid
    for ``days`` days for both TLS server and client use, and is signed by the CA. The CA's
    own private key is not kept: to add or replace a certificate, make a new set. Private
    keys are written readable by their owner only.

    Raises:
        InvalidInput: ``out`` exists as a file, or holds certificates already (``force``
            overwrites them), or ``days`` is not a positive integer.
    """
    import datetime
    import ipaddress
    import os

    x509, hashes, serialization, ec, EKU, NameOID = _crypto()
    if isinstance(days, bool) or not isinstance(days, int) or days < 1:
        raise InvalidInput(f"days must be a positive integer, got {days!r}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidInput(f"--out {out}: exists and is not a directory")
    names = ["ca.pem"] + [f"{r}{ext}" for r in ROLES for ext in (".pem", ".key")]
    present = [n for n in names if (out / n).exists()]
    if present and not force:
        raise InvalidInput(
            f"--out {out}: holds {', '.join(present)} already; give --force to replace them"
        )
    out.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def name(cn: str):
        return x509.Name(
            [
                x509.NameAttribute(NameOID.ORGANIZATION_NAME, "craneassist"),
                x509.NameAttribute(NameOID.COMMON_NAME, cn),
            ]
        )

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = name(ca_name)
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_subject)
        .issuer_name(ca_subject)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(start)
        .not_valid_after(end)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            _key_usage(x509, ca=True),
            critical=True,
        )
        .add_extension(
            x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    written = [out / "ca.pem"]
    (out / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(name(role))
            .issuer_name(ca_subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(
                _key_usage(x509, ca=False),
                critical=True,
            )
            .add_extension(
                x509.ExtendedKeyUsage([EKU.SERVER_AUTH, EKU.CLIENT_AUTH]), critical=False
            )
            .add_extension(
                x509.SubjectAlternativeName(
                    [
                        x509.DNSName(role),
                        x509.DNSName("localhost"),
                        x509.IPAddress(ipaddress.ip_address("127.0.0.1")),
                    ]
                ),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
                critical=False,
            )
            .sign(ca_key, hashes.SHA256())
        )
        (out / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        key_path = out / f"{role}.key"
        pem = key.private_bytes(
            serialization.Encoding.PEM,
            serialization.PrivateFormat.PKCS8,
            serialization.NoEncryption(),
        )
        fd = os.open(key_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(pem)
        os.chmod(key_path, 0o600)
        written += [out / f"{role}.pem", key_path]
    return written


def check_tls_dir(directory: str | Path, role: str, option: str = "--tls") -> Path:
    """``directory`` if it holds ``ca.pem``, ``<role>.pem`` and ``<role>.key``.

    Raises:
        InvalidInput: naming ``option`` and the missing file.
    """
    if role not in ROLES:
        raise InvalidInput(f"role must be one of {ROLES}, got {role!r}")
    d = Path(directory)
    if not d.is_dir():
        raise InvalidInput(
            f"{option} {d}: not a directory (make one with craneassist bridge keys --out DIR)"
        )
    missing = [n for n in ("ca.pem", f"{role}.pem", f"{role}.key") if not (d / n).is_file()]
    if missing:
        raise InvalidInput(
            f"{option} {d}: lacks {', '.join(missing)} (made by craneassist bridge keys --out DIR)"
        )
    return d


def _json5_text(path: Path, option: str) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise InvalidInput(f"{option} {path}: cannot read it: {exc}") from None


def tls_settings(directory: str | Path, role: str, template: str | Path | None = None) -> str:
    """The JSON5 text of zenoh's ``transport/link/tls`` for ``role`` with the certificates in
    ``directory``: the template file (default: the shipped ``tls.json5``) with ``${dir}`` and
    ``${role}`` filled in."""
    d = check_tls_dir(directory, role).resolve()
    path = Path(template) if template is not None else data_file(DEFAULT_TLS)
    text = _json5_text(path, "tls template")
    quoted = json.dumps(str(d))[1:-1]  # the path as a JSON string's contents
    try:
        return string.Template(text).substitute(dir=quoted, role=role)
    except (KeyError, ValueError) as exc:
        raise InvalidInput(
            f"{path}: only ${{dir}} and ${{role}} may be substituted: {exc}"
        ) from None


def acl_settings(path: str | Path | None = None) -> str:
    """The JSON5 text of zenoh's ``access_control`` (default: the shipped ``acl.json5``)."""
    p = Path(path) if path is not None else data_file(DEFAULT_ACL)
    return _json5_text(p, "--acl")
