"""`usvlink certs`: a CA and one certificate per bus identity, as the secured bus needs them."""
from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import yaml
from cryptography import x509
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from test_bus_secure import fleet_yaml

PY = [sys.executable, "-m", "usvlink.cli"]


def certs(*args: str, env=None) -> subprocess.CompletedProcess:
    return subprocess.run(PY + ["certs", *args], capture_output=True, text=True, timeout=60, env=env)


def load(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def test_a_ca_and_one_certificate_per_identity(tmp_path):
    cfg = fleet_yaml(tmp_path, 7447)
    out = tmp_path / "certs"
    r = certs("--config", str(cfg), str(out))
    assert r.returncode == 0, r.stderr
    names = ["usv0", "usv1", "usv2", "cli", "radar", "router", "operator"]
    assert sorted(p.name for p in out.iterdir()) == sorted(["ca.pem", "ca.key"] + [f"{n}.{e}" for n in names
                                                                                  for e in ("pem", "key")])
    for p in out.glob("*.key"):
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    ca = load(out / "ca.pem")
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for n in names:
        c = load(out / f"{n}.pem")
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == n
        assert c.issuer == ca.subject
        c.verify_directly_issued_by(ca)  # raises if the CA did not sign it
        eku = c.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(eku)
        assert not c.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
        assert isinstance(c.public_key(), ec.EllipticCurvePublicKey)
    assert "ca.key off the boats" in r.stderr


def test_run_again_keeps_what_exists_and_adds_a_new_boat_under_the_same_ca(tmp_path):
    cfg = fleet_yaml(tmp_path, 7447)
    out = tmp_path / "certs"
    assert certs("--config", str(cfg), str(out)).returncode == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    r = certs("--config", str(cfg), str(out))
    assert r.returncode == 0 and "wrote nothing" in r.stderr, r.stderr
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    data = yaml.safe_load(cfg.read_text())
    data["vessels"].append({"id": "usv3", "link": "udpout:127.0.0.1:14999", "sysid": 4})
    cfg.write_text(yaml.safe_dump(data))
    r = certs("--config", str(cfg), str(out))
    assert r.returncode == 0 and "wrote usv3.pem, usv3.key;" in r.stderr, r.stderr
    load(out / "usv3.pem").verify_directly_issued_by(load(out / "ca.pem"))
    assert (out / "usv0.pem").read_bytes() == before["usv0.pem"]
    # --force: a new CA, and everything re-issued under it
    assert certs("--config", str(cfg), str(out), "--force").returncode == 0
    assert (out / "ca.pem").read_bytes() != before["ca.pem"]
    load(out / "usv0.pem").verify_directly_issued_by(load(out / "ca.pem"))


def test_bad_arguments_and_a_missing_library_exit_2(tmp_path):
    cfg = fleet_yaml(tmp_path, 7447)
    r = certs("--config", str(cfg), str(tmp_path / "c"), "--days", "0")
    assert r.returncode == 2 and "--days" in r.stderr and "Traceback" not in r.stderr
    (tmp_path / "file").write_text("")
    r = certs("--config", str(cfg), str(tmp_path / "file"))
    assert r.returncode == 2 and "not a folder" in r.stderr
    # without cryptography (the certs extra) the command says how to get it, and writes nothing
    blocker = tmp_path / "block" / "cryptography"
    blocker.mkdir(parents=True)
    (blocker / "__init__.py").write_text("raise ImportError('blocked for the test')\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path / "block"), os.environ.get("PYTHONPATH", "")])}
    r = certs("--config", str(cfg), str(tmp_path / "none"), env=env)
    assert r.returncode == 2 and "pip install 'usvlink[certs]'" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "none").exists()
