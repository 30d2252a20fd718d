"""Credentials of the OPC UA server: scrypt users file, login back-off, self-signed certificate."""
from __future__ import annotations

import base64
import hashlib
import stat
from pathlib import Path

import pytest

from rtmd.daemon.opcua_auth import (
    SCRYPT_N,
    SCRYPT_P,
    SCRYPT_R,
    PasswordChecker,
    UsersFileError,
    add_user,
    hash_password,
    make_certificate,
    read_users,
    verify_password,
)


def test_the_hash_is_rfc7914_scrypt_of_the_password_and_salt() -> None:
    salt = bytes(range(16))
    enc = hash_password("correct horse", salt=salt)
    scheme, n, r, p, salt_b64, dk_b64 = enc.split("$")
    want = hashlib.scrypt(b"correct horse", salt=salt, n=SCRYPT_N, r=SCRYPT_R, p=SCRYPT_P, dklen=32)
    assert (scheme, int(n), int(r), int(p)) == ("scrypt", 2 ** 14, 8, 1)
    assert base64.b64decode(salt_b64) == salt and base64.b64decode(dk_b64) == want
    assert verify_password("correct horse", enc) and not verify_password("correct horsE", enc)
    assert hash_password("correct horse") != hash_password("correct horse")  # a fresh salt each time


def test_add_user_writes_a_private_file_and_replaces_a_user(tmp_path: Path) -> None:
    f = tmp_path / "users"
    assert add_user(f, "ann", "operator", "password-1") is False
    assert add_user(f, "bob", "viewer", "password-2") is False
    assert add_user(f, "ann", "engineer", "password-3") is True
    users = read_users(f)
    assert {u.name: u.role for u in users.values()} == {"ann": "engineer", "bob": "viewer"}
    assert verify_password("password-3", users["ann"].hash) and not verify_password("password-1", users["ann"].hash)
    assert stat.S_IMODE(f.stat().st_mode) & 0o007 == 0
    assert "password" not in f.read_text()


@pytest.mark.parametrize("line, why", [
    ("ann:operator", "expected NAME:ROLE:HASH"),
    ("ann:root:scrypt$16384$8$1$AA==$AA==", "role 'root'"),
    ("a n:operator:scrypt$16384$8$1$AA==$AA==", "user name 'a n'"),
    ("ann:operator:md5$x", "bad password hash"),
    ("ann:operator:scrypt$1000$8$1$AA==$AA==", "bad password hash"),
])
def test_a_bad_users_file_is_refused_naming_the_line(tmp_path: Path, line: str, why: str) -> None:
    f = tmp_path / "users"
    f.write_text(f"# comment\n\n{line}\n")
    with pytest.raises(UsersFileError, match=rf"{f}:3: .*{why}".replace("$", r"\$").replace("(", r"\(")):
        read_users(f)


def test_a_duplicate_user_and_a_short_password_are_refused(tmp_path: Path) -> None:
    f = tmp_path / "users"
    add_user(f, "ann", "operator", "password-1")
    f.write_text(f.read_text() + f.read_text().splitlines()[-1] + "\n")
    with pytest.raises(UsersFileError, match="ann appears twice"):
        read_users(f)
    with pytest.raises(UsersFileError, match="at least 8"):
        add_user(tmp_path / "other", "ann", "operator", "short")
    assert not (tmp_path / "other").exists()


def test_a_failed_login_refuses_every_login_for_the_backoff(tmp_path: Path) -> None:
    f = tmp_path / "users"
    add_user(f, "ann", "operator", "password-1")
    now = [100.0]
    checker = PasswordChecker(read_users(f), backoff_wall_s=1.0, clock=lambda: now[0])
    assert checker.check("ann", "password-1").role == "operator"
    assert checker.check("ann", "wrong") is None
    now[0] += 0.5
    assert checker.check("ann", "password-1") is None  # backing off: even the right password
    now[0] += 0.6
    assert checker.check("ann", "password-1") is not None
    assert checker.check("nobody", "password-1") is None


def test_the_certificate_carries_the_application_uri_and_hosts(tmp_path: Path) -> None:
    from cryptography import x509
    from cryptography.hazmat.primitives.serialization import load_pem_private_key

    cert_path, key_path = make_certificate(tmp_path / "pki", application_uri="urn:test:x", hosts=("mold1", "10.0.0.7"))
    cert = x509.load_pem_x509_certificate(cert_path.read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.UniformResourceIdentifier) == ["urn:test:x"]
    assert san.get_values_for_type(x509.DNSName) == ["mold1"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["10.0.0.7"]
    key = load_pem_private_key(key_path.read_bytes(), password=None)
    assert key.key_size == 2048 and cert.public_key().public_numbers() == key.public_key().public_numbers()
    assert stat.S_IMODE(key_path.stat().st_mode) == 0o600
    with pytest.raises(FileExistsError, match="--force"):
        make_certificate(tmp_path / "pki")
