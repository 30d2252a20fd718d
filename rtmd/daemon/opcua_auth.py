"""Credentials of the OPC UA server: the users file (salted scrypt hashes, a role each) and a
self-signed application certificate.

The users file is text, one user a line, ``#`` comments allowed::

    NAME:ROLE:scrypt$N$r$p$SALT_B64$HASH_B64

``ROLE`` is one of :data:`ROLES`: ``viewer`` reads and subscribes, ``operator`` and ``engineer``
may also call the methods (start, release, pause, resume, abort, ack). A name holds letters,
digits, ``._-`` only. Written with ``rtmd opcua add-user FILE NAME --role ROLE`` (mode 0640,
replaced atomically). The hash is RFC 7914 scrypt (``hashlib.scrypt``), compared in constant time.

The certificate (``rtmd opcua make-cert DIR``) is RSA 2048 / SHA-256 with the application URI in
its subjectAltName, as security policy Basic256Sha256 requires; it uses ``cryptography`` (a
dependency of asyncua, so installed with the ``rtmd[opcua]`` extra).
"""
from __future__ import annotations

import base64
import datetime
import hashlib
import hmac
import ipaddress
import re
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from rtmd.core.atomic import write_bytes_atomic, write_text_atomic

__all__ = [
    "ROLES",
    "METHOD_ROLES",
    "DEFAULT_APPLICATION_URI",
    "UserEntry",
    "UsersFileError",
    "hash_password",
    "verify_password",
    "read_users",
    "add_user",
    "PasswordChecker",
    "make_certificate",
]

#: Roles of the users file, least to most privileged.
ROLES = ("viewer", "operator", "engineer")
#: Roles that may call the server's methods (they all go through ``ControlLoop.command``).
METHOD_ROLES = frozenset({"operator", "engineer"})
#: Application URI of the server (and of its certificate's subjectAltName) unless configured.
DEFAULT_APPLICATION_URI = "urn:rtmd:opcua-server"

#: Permission bits of the users file (the service group reads it) and of the private key (owner only).
USERS_FILE_PERMISSIONS = 0o640
KEY_FILE_PERMISSIONS = 0o600
#: scrypt cost parameters (RFC 7914): N = 2**14, r = 8, p = 1 (about 16 MB, tens of ms a check).
SCRYPT_N = 2 ** 14
SCRYPT_R = 8
SCRYPT_P = 1
#: Salt and derived-key lengths, bytes.
SALT_BYTES = 16
HASH_BYTES = 32
#: Shortest password ``add-user`` accepts, characters.
MIN_PASSWORD_CHARS = 8
#: After a failed login every further login is refused for this long, wall s, without hashing:
#: a password guesser cannot keep the event loop (which also runs the control) busy with scrypt.
LOGIN_BACKOFF_WALL_S = 1.0
#: RSA key size of the generated certificate, bits (Basic256Sha256: 2048..4096).
RSA_KEY_BITS = 2048
#: Validity of the generated certificate, days.
CERT_VALID_DAYS = 3650

_NAME = re.compile(r"[A-Za-z0-9._-]{1,64}")
_SCHEME = "scrypt"


class UsersFileError(ValueError):
    """A users file or a user entry is invalid; the message names the file and line."""


@dataclass(frozen=True)
class UserEntry:
    """One user of the users file: name, role (one of :data:`ROLES`) and the encoded hash."""

    name: str
    role: str
    hash: str

    def line(self) -> str:
        """The entry as a line of the users file."""
        return f"{self.name}:{self.role}:{self.hash}"


def _b64(b: bytes) -> str:
    return base64.b64encode(b).decode("ascii")


def hash_password(password: str, *, salt: bytes | None = None) -> str:
    """The encoded scrypt hash of ``password`` with a fresh random salt (``scrypt$N$r$p$salt$hash``)."""
    salt = secrets.token_bytes(SALT_BYTES) if salt is None else salt
    dk = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P,
                        dklen=HASH_BYTES, maxmem=64 * 1024 * 1024)
    return f"{_SCHEME}${SCRYPT_N}${SCRYPT_R}${SCRYPT_P}${_b64(salt)}${_b64(dk)}"


def _parse_hash(encoded: str) -> tuple[int, int, int, bytes, bytes]:
    parts = encoded.split("$")
    if len(parts) != 6 or parts[0] != _SCHEME:
        raise ValueError(f"not a {_SCHEME}$N$r$p$salt$hash string")
    n, r, p = (int(x) for x in parts[1:4])
    if n < 2 or n & (n - 1) or r < 1 or p < 1:
        raise ValueError(f"bad scrypt parameters N={n} r={r} p={p}")
    return n, r, p, base64.b64decode(parts[4], validate=True), base64.b64decode(parts[5], validate=True)


def verify_password(password: str, encoded: str) -> bool:
    """True when ``password`` matches the encoded hash (constant-time comparison)."""
    n, r, p, salt, want = _parse_hash(encoded)
    got = hashlib.scrypt(password.encode("utf-8"), salt=salt, n=n, r=r, p=p, dklen=len(want),
                         maxmem=64 * 1024 * 1024)
    return hmac.compare_digest(got, want)


def read_users(path: Path) -> dict[str, UserEntry]:
    """The users of ``path`` by name.

    Raises
    ------
    UsersFileError
        ``PATH:LINE: reason`` for a malformed line, an unknown role, a bad hash or a duplicate name.
    OSError
        The file cannot be read.
    """
    users: dict[str, UserEntry] = {}
    for no, raw in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split(":")
        if len(fields) != 3:
            raise UsersFileError(f"{path}:{no}: expected NAME:ROLE:HASH, got {len(fields)} field(s)")
        name, role, enc = fields
        if not _NAME.fullmatch(name):
            raise UsersFileError(f"{path}:{no}: user name {name!r}: letters, digits and ._- only (1..64)")
        if role not in ROLES:
            raise UsersFileError(f"{path}:{no}: user {name}: role {role!r} is not one of {', '.join(ROLES)}")
        try:
            _parse_hash(enc)
        except ValueError as err:
            raise UsersFileError(f"{path}:{no}: user {name}: bad password hash ({err})") from None
        if name in users:
            raise UsersFileError(f"{path}:{no}: user {name} appears twice")
        users[name] = UserEntry(name, role, enc)
    return users


def add_user(path: Path, name: str, role: str, password: str) -> bool:
    """Add or replace ``name`` in the users file ``path`` (created 0640 if absent); True if replaced.

    The file is rewritten atomically (temporary file, fsync, rename); other users are kept as they are.

    Raises
    ------
    UsersFileError
        A bad name, role or too short a password (nothing written), or an invalid existing file.
    """
    if not _NAME.fullmatch(name):
        raise UsersFileError(f"user name {name!r}: letters, digits and ._- only (1..64)")
    if role not in ROLES:
        raise UsersFileError(f"role {role!r} is not one of {', '.join(ROLES)}")
    if len(password) < MIN_PASSWORD_CHARS:
        raise UsersFileError(f"password of {name}: at least {MIN_PASSWORD_CHARS} characters")
    path = Path(path)
    users = read_users(path) if path.exists() else {}
    replaced = name in users
    users[name] = UserEntry(name, role, hash_password(password))
    text = "# rtmd OPC UA users: NAME:ROLE:scrypt hash (rtmd opcua add-user)\n" + \
        "".join(u.line() + "\n" for u in users.values())
    write_text_atomic(path, text, permissions=USERS_FILE_PERMISSIONS)
    return replaced


class PasswordChecker:
    """Checks a username and password against a users file read once; failed logins back off.

    Parameters
    ----------
    users : the users by name (:func:`read_users`).
    backoff_wall_s : after a failed login, every login is refused for this long (wall s) without hashing.
    clock : monotonic wall clock, s.
    """

    def __init__(self, users: dict[str, UserEntry], *, backoff_wall_s: float = LOGIN_BACKOFF_WALL_S,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.users = dict(users)
        self.backoff_wall_s = float(backoff_wall_s)
        self._clock = clock
        self._blocked_until = -float("inf")

    def check(self, name: str | None, password: str | None) -> UserEntry | None:
        """The user when ``name`` and ``password`` match, else None (unknown user, wrong password, backing off)."""
        now = self._clock()
        if now < self._blocked_until:
            return None
        entry = self.users.get(name or "")
        if entry is not None and password is not None and verify_password(password, entry.hash):
            return entry
        if entry is None:  # same cost as a wrong password: the timing tells no names
            hash_password(password or "")
        self._blocked_until = now + self.backoff_wall_s
        return None


def make_certificate(directory: Path, *, application_uri: str = DEFAULT_APPLICATION_URI,
                     hosts: tuple[str, ...] = ("localhost", "127.0.0.1"), common_name: str = "rtmd",
                     days: int = CERT_VALID_DAYS, overwrite: bool = False) -> tuple[Path, Path]:
    """Write a self-signed certificate ``DIR/cert.pem`` and its key ``DIR/key.pem`` (mode 0600).

    The subjectAltName holds ``application_uri`` (OPC UA Part 6, 6.2.2) and each of ``hosts`` (DNS
    names or IP addresses). Refused when either file exists unless ``overwrite``.

    Returns
    -------
    (certificate path, key path)
    """
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import rsa
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    directory = Path(directory)
    cert_path, key_path = directory / "cert.pem", directory / "key.pem"
    for p in (cert_path, key_path):
        if p.exists() and not overwrite:
            raise FileExistsError(f"{p} exists (use --force to replace it)")
    directory.mkdir(parents=True, exist_ok=True)
    key = rsa.generate_private_key(public_exponent=65537, key_size=RSA_KEY_BITS)
    names: list[x509.GeneralName] = [x509.UniformResourceIdentifier(application_uri)]
    for h in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(h)))
        except ValueError:
            names.append(x509.DNSName(h))
    subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, common_name),
                         x509.NameAttribute(NameOID.ORGANIZATION_NAME, "rtmd")])
    now = datetime.datetime.now(datetime.UTC)
    cert = (x509.CertificateBuilder().subject_name(subject).issuer_name(subject).public_key(key.public_key())
            .serial_number(x509.random_serial_number()).not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=days))
            .add_extension(x509.SubjectAlternativeName(names), critical=False)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.KeyUsage(digital_signature=True, content_commitment=True, key_encipherment=True,
                                         data_encipherment=True, key_agreement=False, key_cert_sign=False,
                                         crl_sign=False, encipher_only=False, decipher_only=False), critical=True)
            .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                           critical=False)
            .sign(key, hashes.SHA256()))
    write_bytes_atomic(key_path, key.private_bytes(serialization.Encoding.PEM,
                                                   serialization.PrivateFormat.TraditionalOpenSSL,
                                                   serialization.NoEncryption()), permissions=KEY_FILE_PERMISSIONS)
    write_bytes_atomic(cert_path, cert.public_bytes(serialization.Encoding.PEM))
    return cert_path, key_path
