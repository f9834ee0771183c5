"""bridgenav certs: the CA, the two identities and the users files of the secure configs."""

from __future__ import annotations

import json
import stat
from pathlib import Path

import pytest
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID
from typer.testing import CliRunner

from bridgenav.certs import BASE_CN, ROBOT_CN, write_certificates
from bridgenav.cli import app
from bridgenav.errors import InvalidInputError


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _cn(cert: x509.Certificate) -> str:
    return cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value


class TestWriteCertificates:
    def test_identities_signed_by_the_ca_with_the_names_the_configs_match(
            self, tmp_path: Path) -> None:
        made = write_certificates(tmp_path / "tls", "10.200.0.1")
        d = made.directory
        ca = _cert(d / "ca.pem")
        assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        for who, cn in (("robot", ROBOT_CN), ("base", BASE_CN)):
            cert = _cert(d / f"{who}-cert.pem")
            assert _cn(cert) == cn and cert.issuer == ca.subject
            ca.public_key().verify(cert.signature, cert.tbs_certificate_bytes,
                                   ec.ECDSA(cert.signature_hash_algorithm))
            assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        san = _cert(d / "robot-cert.pem").extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value
        assert [str(ip) for ip in san.get_values_for_type(x509.IPAddress)] == ["10.200.0.1"]

    def test_a_host_name_becomes_a_dns_name(self, tmp_path: Path) -> None:
        made = write_certificates(tmp_path, "robot.local")
        san = _cert(made.directory / "robot-cert.pem").extensions.get_extension_for_class(
            x509.SubjectAlternativeName).value
        assert "robot.local" in san.get_values_for_type(x509.DNSName)

    def test_secrets_are_0600_certificates_0644(self, tmp_path: Path) -> None:
        made = write_certificates(tmp_path, "10.200.0.1")
        modes = {n: stat.S_IMODE((made.directory / n).stat().st_mode) for n in made.files}
        secret = {"ca-key.pem", "robot-key.pem", "base-key.pem", "robot-users.txt",
                  "base-users.txt", "passwords.json"}
        assert {n for n, m in modes.items() if m == 0o600} == secret
        assert all(modes[n] == 0o644 for n in set(made.files) - secret)

    def test_users_files_hold_the_configs_users(self, tmp_path: Path) -> None:
        made = write_certificates(tmp_path, "10.200.0.1")
        d = made.directory
        robot = dict(ln.split(":", 1) for ln in (d / "robot-users.txt").read_text().split())
        base = dict(ln.split(":", 1) for ln in (d / "base-users.txt").read_text().split())
        assert set(robot) == {"robot", "base"} and set(base) == {"base-service"}
        assert {**robot, **base} == made.passwords == json.loads((d / "passwords.json")
                                                                 .read_text())
        assert len(set(made.passwords.values())) == 3
        assert all(len(p) >= 24 for p in made.passwords.values())

    def test_never_overwrites(self, tmp_path: Path) -> None:
        write_certificates(tmp_path, "10.200.0.1")
        before = (tmp_path / "ca-key.pem").read_bytes()
        with pytest.raises(InvalidInputError, match=r"already holds ca\.pem"):
            write_certificates(tmp_path, "10.200.0.1")
        assert (tmp_path / "ca-key.pem").read_bytes() == before

    @pytest.mark.parametrize(("host", "days", "match"), [
        ("", 1, "not an address"), ("a b", 1, "not an address"), ("h", 0, "days")])
    def test_bad_arguments(self, tmp_path: Path, host: str, days: int, match: str) -> None:
        with pytest.raises(InvalidInputError, match=match):
            write_certificates(tmp_path, host, days=days)


def test_cli(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["certs", str(tmp_path / "x"), "--robot-host", "10.0.0.2"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "x" / "robot-cert.pem").is_file()
    again = CliRunner().invoke(app, ["certs", str(tmp_path / "x"), "--robot-host", "10.0.0.2"])
    assert again.exit_code == 1 and "not overwritten" in again.output
