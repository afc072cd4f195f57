"""Tokens and TLS: a server started with a tokens file (from `firl token create`) and a
certificate from openssl, reached as a client would."""

from __future__ import annotations

import shutil
import subprocess

import pytest

import firl
from conftest import Server, run_firl
from firl import skills


def token(role: str, label: str) -> tuple[str, str]:
    """A new token and its tokens-file line."""
    out = run_firl("token", "create", "--role", role, "--label", label)
    fields = dict(
        line.split(":", 1) for line in out.splitlines() if line.startswith(("token:", "line:"))
    )
    return fields["token"].strip(), fields["line"].strip()


@pytest.fixture(scope="module")
def tokens():
    return {role: token(role, f"python-{role}") for role in ("reader", "instructor", "operator")}


@pytest.fixture(scope="module")
def guarded(tmp_path_factory, tokens):
    """A server requiring tokens."""
    root = tmp_path_factory.mktemp("auth")
    (root / "tokens").write_text("".join(line + "\n" for _, line in tokens.values()))
    s = Server(root / "data", "--tokens-file", str(root / "tokens"))
    yield s
    s.stop()


def test_calls_need_a_token_with_the_right_role(guarded, tokens, nets, monkeypatch):
    monkeypatch.delenv("FIRL_TOKEN", raising=False)
    with guarded.client() as anonymous:
        with pytest.raises(firl.FirlError) as e:
            anonymous.list_skills()
        assert e.value.code_name == "UNAUTHENTICATED"
    with guarded.client(token="firl_" + "0" * 64) as unknown:
        with pytest.raises(firl.FirlError) as e:
            unknown.list_skills()
        assert e.value.code_name == "UNAUTHENTICATED"

    with guarded.client(token=tokens["reader"][0]) as reader:
        assert len(reader.list_skills()) == 6
        with pytest.raises(firl.FirlError) as e:
            reader.create_task("guarded-task", ["open-red"])
        assert e.value.code_name == "PERMISSION_DENIED"
        assert "needs role instructor" in e.value.message and "python-reader" in e.value.message

    with guarded.client(token=tokens["instructor"][0]) as instructor:
        assert instructor.create_task("guarded-task", ["open-red"]).spec.name == "guarded-task"
        weights = skills.numpy_weights(nets["left"], activation="tanh")
        with pytest.raises(firl.FirlError) as e:
            instructor.put_skill("guarded-skill", weights, skills.box([4]), skills.discrete(2))
        assert e.value.code_name == "PERMISSION_DENIED"

    # The token from FIRL_TOKEN, as firl's own clients take it.
    monkeypatch.setenv("FIRL_TOKEN", tokens["operator"][0])
    with guarded.client() as operator:
        weights = skills.numpy_weights(nets["left"], activation="tanh")
        assert (
            operator.put_skill(
                "guarded-skill", weights, skills.box([4]), skills.discrete(2)
            ).version
            == 1
        )


def openssl(*args: str, cwd) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_tls_with_a_private_ca_and_a_token(tmp_path, tokens, monkeypatch):
    monkeypatch.delenv("FIRL_TOKEN", raising=False)
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes"]
    openssl(
        "req",
        "-x509",
        *ec,
        "-days",
        "2",
        "-subj",
        "/CN=firl test CA",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        cwd=tmp_path,
    )
    openssl(
        "req",
        *ec,
        "-subj",
        "/CN=localhost",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        cwd=tmp_path,
    )
    (tmp_path / "server.ext").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nextendedKeyUsage=serverAuth\n"
    )
    openssl(
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-days",
        "2",
        "-extfile",
        "server.ext",
        "-out",
        "server.pem",
        cwd=tmp_path,
    )
    (tmp_path / "tokens").write_text(tokens["reader"][1] + "\n")
    s = Server(
        tmp_path / "data",
        "--tokens-file",
        str(tmp_path / "tokens"),
        "--tls-cert",
        str(tmp_path / "server.pem"),
        "--tls-key",
        str(tmp_path / "server.key"),
    )
    try:
        port = s.address.rsplit(":", 1)[1]
        url = f"https://localhost:{port}"
        with firl.Client(url, token=tokens["reader"][0], ca=tmp_path / "ca.pem") as c:
            assert len(c.list_skills()) == 6
        with firl.Client(
            f"localhost:{port}", tls=True, token=tokens["reader"][0], ca=tmp_path / "ca.pem"
        ) as c:
            c.ping()
        with firl.Client(url, token=tokens["reader"][0]) as untrusted:  # the system roots only
            with pytest.raises(firl.FirlError) as e:
                untrusted.ping()
            assert e.value.code_name == "UNAVAILABLE"
        with firl.Client(f"http://localhost:{port}", token=tokens["reader"][0]) as plaintext:
            with pytest.raises(firl.FirlError) as e:
                plaintext.ping()
            assert e.value.code_name == "UNAVAILABLE"
    finally:
        s.stop()
