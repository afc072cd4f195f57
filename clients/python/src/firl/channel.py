"""How the client reaches a server: the address, TLS, and the bearer token on every call."""

from __future__ import annotations

import collections
from collections.abc import Sequence
from pathlib import Path

import grpc

# Large enough for GetSkill with weights (the Rust client allows the same).
MAX_RECEIVE_BYTES = 64 * 1024 * 1024


def parse_server(server: str, tls: bool) -> tuple[str, bool]:
    """(host:port, use TLS) from "host:port", "http://host:port" or "https://host:port"."""
    if "://" in server:
        scheme, _, address = server.partition("://")
        if scheme not in ("http", "https"):
            raise ValueError(
                f"server: {server!r} must start with http:// or https:// (or be host:port)"
            )
        secure = scheme == "https"
        if tls and not secure:
            raise ValueError(f"server: tls=True needs an https:// URL or host:port, got {server!r}")
    else:
        address, secure = server, tls
    address = address.rstrip("/")
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise ValueError(f"server: {server!r} has no host:port")
    return address, secure


def _read(path, what: str) -> bytes:
    try:
        return Path(path).read_bytes()
    except OSError as e:
        raise ValueError(f"{what}: cannot read {path}: {e.strerror}") from None


class _CallDetails(
    collections.namedtuple(
        "_CallDetails",
        ("method", "timeout", "metadata", "credentials", "wait_for_ready", "compression"),
    ),
    grpc.ClientCallDetails,
):
    pass


class _BearerToken(
    grpc.UnaryUnaryClientInterceptor,
    grpc.UnaryStreamClientInterceptor,
    grpc.StreamUnaryClientInterceptor,
    grpc.StreamStreamClientInterceptor,
):
    """Adds `authorization: Bearer <token>` to every call (plaintext channels included, which
    grpc's call credentials refuse)."""

    def __init__(self, token: str):
        self._header = ("authorization", f"Bearer {token.strip()}")

    def _details(self, d):
        metadata = list(d.metadata or []) + [self._header]
        return _CallDetails(
            d.method, d.timeout, metadata, d.credentials, d.wait_for_ready, d.compression
        )

    def intercept_unary_unary(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_unary_stream(self, continuation, details, request):
        return continuation(self._details(details), request)

    def intercept_stream_unary(self, continuation, details, requests):
        return continuation(self._details(details), requests)

    def intercept_stream_stream(self, continuation, details, requests):
        return continuation(self._details(details), requests)


def open_channel(
    server: str,
    *,
    token: str | None,
    tls: bool,
    ca,
    cert,
    key,
    options: Sequence[tuple[str, object]],
) -> grpc.Channel:
    address, secure = parse_server(server, tls)
    opts = [("grpc.max_receive_message_length", MAX_RECEIVE_BYTES), *options]
    if secure:
        if (cert is None) != (key is None):
            raise ValueError("cert/key: a client certificate needs both its cert and its key")
        credentials = grpc.ssl_channel_credentials(
            root_certificates=_read(ca, "ca") if ca is not None else None,
            private_key=_read(key, "key") if key is not None else None,
            certificate_chain=_read(cert, "cert") if cert is not None else None,
        )
        channel = grpc.secure_channel(address, credentials, options=opts)
    else:
        if ca is not None or cert is not None or key is not None:
            raise ValueError(f"ca/cert/key need an https:// server (or tls=True), got {server!r}")
        channel = grpc.insecure_channel(address, options=opts)
    if token:
        if not token.strip().isascii() or not token.strip().isprintable():
            raise ValueError("token: not a valid header value (printable ASCII)")
        channel = grpc.intercept_channel(channel, _BearerToken(token))
    return channel
