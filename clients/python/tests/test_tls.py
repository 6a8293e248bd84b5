"""TLS, mTLS and bearer tokens against a real ``wysiwyd serve``: the right CA and token get a frame
densified; a wrong CA, an expired certificate, a missing client certificate and a missing or wrong
token are refused, each as the client reports it. Certificates are made at test time (``_certs``)."""

from __future__ import annotations

import json
import ssl
import urllib.error
import urllib.request

import grpc
import pytest

from wysiwyd_client import NO_RETRY, Client, WysiwydError

from _certs import TOKEN, make_pki
from _frames import CALIB, box_frame
from _server import start_server


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    return make_pki(tmp_path_factory.mktemp("pki"))


@pytest.fixture(scope="module")
def tls_server(binary, ort_lib, pki, tmp_path_factory):
    """TLS and a token file, health not exempt."""
    s = start_server(binary, ort_lib, tmp_path_factory.mktemp("tls"), extra=pki.serve_args(), name="tls",
                     tls=True, token=TOKEN)
    yield s
    s.stop()


def densify(client: Client):
    f = box_frame()
    return client.densify(f.points, CALIB, [f.mask], frame_id="tls")


def test_the_right_ca_and_token_densify(tls_server, pki):
    with Client(tls_server.target, root_certificates=pki.read("ca.pem"), token=TOKEN) as c:
        # The fixture waited for HTTP readiness; gRPC health follows it a poll later.
        c.wait_ready(timeout=30)
        r = densify(c)
        assert len(r.instances) == 1


@pytest.mark.parametrize("token, reason", [(None, "TOKEN_MISSING"), ("py-test-token-2", "TOKEN_INVALID")])
def test_a_missing_or_wrong_token_is_unauthenticated(tls_server, pki, token, reason):
    with Client(tls_server.target, root_certificates=pki.read("ca.pem"), token=token, retry=NO_RETRY) as c:
        assert not c.ready()
        with pytest.raises(WysiwydError) as info:
            densify(c)
    e = info.value
    assert (e.code, e.reason, e.domain) == (grpc.StatusCode.UNAUTHENTICATED, reason, "wysiwyd")
    assert TOKEN not in e.message and not e.retryable


def test_a_wrong_ca_is_refused(tls_server, pki):
    with Client(tls_server.target, root_certificates=pki.read("other-ca.pem"), token=TOKEN, retry=NO_RETRY,
                timeout=10) as c:
        assert not c.ready(timeout=5)
        with pytest.raises(WysiwydError) as info:
            densify(c)
    assert info.value.code == grpc.StatusCode.UNAVAILABLE


def test_http_needs_the_token_too(tls_server, pki):
    context = ssl.create_default_context(cafile=str(pki.path("ca.pem")))
    request = urllib.request.Request(f"{tls_server.http}/v1/info")
    with pytest.raises(urllib.error.HTTPError) as info:
        urllib.request.urlopen(request, timeout=10, context=context)
    assert info.value.code == 401
    assert info.value.headers["WWW-Authenticate"].startswith("Bearer")
    body = json.loads(info.value.read())
    assert body["error"]["status"] == "UNAUTHENTICATED"
    request.add_header("authorization", f"Bearer {TOKEN}")
    with urllib.request.urlopen(request, timeout=10, context=context) as r:
        assert r.status == 200 and json.loads(r.read())["contract"]


def test_an_expired_certificate_and_a_missing_client_certificate(binary, ort_lib, pki, tmp_path_factory):
    """One server with an expired certificate that also requires client certificates: a client
    that trusts the CA still refuses it; against the valid certificate, mTLS needs the client's."""
    log_dir = tmp_path_factory.mktemp("expired")
    expired = start_server(binary, ort_lib, log_dir, extra=pki.serve_args(expired=True, tokens=None),
                           name="expired", tls=True)
    try:
        with Client(expired.target, root_certificates=pki.read("ca.pem"), retry=NO_RETRY, timeout=10) as c:
            assert not c.ready(timeout=5)
    finally:
        expired.stop()
    mutual = start_server(binary, ort_lib, log_dir, extra=pki.serve_args(client_ca=True, tokens=None),
                          name="mtls", tls=True, client_cert=(pki.path("client.pem"), pki.path("client.key")))
    try:
        ca = pki.read("ca.pem")
        with Client(mutual.target, root_certificates=ca, retry=NO_RETRY, timeout=10) as c:
            assert not c.ready(timeout=5)
        with Client(mutual.target, root_certificates=ca, private_key=pki.read("client.key"),
                    certificate_chain=pki.read("client.pem")) as c:
            c.wait_ready(timeout=30)
    finally:
        mutual.stop()


def test_credentials_and_pem_bytes_do_not_mix():
    with pytest.raises(ValueError):
        Client("127.0.0.1:1", credentials=grpc.ssl_channel_credentials(), root_certificates=b"x")
    with pytest.raises(ValueError):
        Client("127.0.0.1:1", private_key=b"k")
    with pytest.raises(ValueError):
        Client("127.0.0.1:1", token="has space")
