"""``rtmd opcua make-cert`` and ``rtmd opcua add-user``: files a daemon config then uses."""
from __future__ import annotations

import io
from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, main
from rtmd.daemon.config import parse_config
from rtmd.daemon.opcua_auth import read_users, verify_password


def test_make_cert_and_add_user_produce_what_the_opcua_section_accepts(tmp_path: Path, monkeypatch,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("asyncua")
    assert main(["opcua", "make-cert", str(tmp_path / "pki")]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO("s3cret-pass\n"))
    assert main(["opcua", "add-user", str(tmp_path / "users"), "olga", "--role", "operator", "--password-stdin"]) == 0
    out = capsys.readouterr().out
    assert f"certificate {tmp_path / 'pki' / 'cert.pem'}" in out and "added olga (operator)" in out
    assert verify_password("s3cret-pass", read_users(tmp_path / "users")["olga"].hash)
    cfg = parse_config({"opcua": {"enabled": True, "certificate": "pki/cert.pem", "private_key": "pki/key.pem",
                                  "users_file": "users"}}, base=tmp_path)
    assert cfg.opcua.certificate == tmp_path / "pki" / "cert.pem" and cfg.opcua.users_file.is_file()
    assert main(["opcua", "make-cert", str(tmp_path / "pki")]) == EXIT_USER_ERROR  # exists: not replaced
    assert "exists (use --force" in capsys.readouterr().err


def test_add_user_refuses_a_short_password_and_writes_nothing(tmp_path: Path, monkeypatch,
                                                               capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setattr("sys.stdin", io.StringIO("short\n"))
    assert main(["opcua", "add-user", str(tmp_path / "users"), "olga", "--role", "operator",
                 "--password-stdin"]) == EXIT_USER_ERROR
    assert "at least 8 characters" in capsys.readouterr().err and not (tmp_path / "users").exists()
