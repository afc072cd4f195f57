"""How the client reaches a server: the address, TLS, and the bearer token on every call."""

from __future__ import annotations

import collections
import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeAlias, TypeVar

import grpc

from .errors import InvalidArgument

# A file path as the client takes one (ca, cert, key).
PathLike: TypeAlias = str | os.PathLike[str]
Request = TypeVar("Request")

# Large enough for GetSkill with weights (the Rust client allows the same).
MAX_RECEIVE_BYTES = 64 * 1024 * 1024


def parse_server(server: str, tls: bool) -> tuple[str, bool]:
    """(host:port, use TLS) from "host:port", "http://host:port" or "https://host:port"."""
    if "://" in server:
        scheme, _, address = server.partition("://")
        if scheme not in ("http", "https"):
            raise InvalidArgument(
                f"server: {server!r} must start with http:// or https:// (or be host:port)"
            )
        secure = scheme == "https"
        if tls and not secure:
            raise InvalidArgument(
                f"server: tls=True needs an https:// URL or host:port, got {server!r}"
            )
    else:
        address, secure = server, tls
    address = address.rstrip("/")
    host, sep, port = address.rpartition(":")
    if not sep or not host or not port.isdigit():
        raise InvalidArgument(f"server: {server!r} has no host:port")
    return address, secure


def _read(path: PathLike, what: str) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read()
    except OSError as e:
        raise InvalidArgument(f"{what}: cannot read {os.fspath(path)}: {e.strerror}") from None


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

    def __init__(self, token: str) -> None:
        self._header = ("authorization", f"Bearer {token.strip()}")

    def _details(self, d: grpc.ClientCallDetails) -> grpc.ClientCallDetails:
        metadata = [*(d.metadata or []), self._header]
        details: grpc.ClientCallDetails = _CallDetails(
            d.method, d.timeout, metadata, d.credentials, d.wait_for_ready, d.compression
        )
        return details

    # grpc calls these with its own continuation and call objects; their types (generic per
    # call in types-grpcio) are passed through unchanged.
    def intercept_unary_unary(
        self,
        continuation: Callable[[grpc.ClientCallDetails, Request], Any],
        client_call_details: grpc.ClientCallDetails,
        request: Request,
    ) -> Any:
        return continuation(self._details(client_call_details), request)

    def intercept_unary_stream(
        self,
        continuation: Callable[[grpc.ClientCallDetails, Request], Any],
        client_call_details: grpc.ClientCallDetails,
        request: Request,
    ) -> Any:
        return continuation(self._details(client_call_details), request)

    def intercept_stream_unary(
        self,
        continuation: Callable[[grpc.ClientCallDetails, Iterator[Request]], Any],
        client_call_details: grpc.ClientCallDetails,
        request_iterator: Iterator[Request],
    ) -> Any:
        return continuation(self._details(client_call_details), request_iterator)

    def intercept_stream_stream(
        self,
        continuation: Callable[[grpc.ClientCallDetails, Iterator[Request]], Any],
        client_call_details: grpc.ClientCallDetails,
        request_iterator: Iterator[Request],
    ) -> Any:
        return continuation(self._details(client_call_details), request_iterator)


def open_channel(
    server: str,
    *,
    token: str | None,
    tls: bool,
    ca: PathLike | None,
    cert: PathLike | None,
    key: PathLike | None,
    options: Sequence[tuple[str, Any]],
) -> grpc.Channel:
    """A channel to `server` (see parse_server): TLS with `ca` (default: the system's roots)
    and the client certificate `cert`/`key`, or plaintext; `token` on every call."""
    address, secure = parse_server(server, tls)
    opts = [("grpc.max_receive_message_length", MAX_RECEIVE_BYTES), *options]
    if secure:
        if (cert is None) != (key is None):
            raise InvalidArgument("cert/key: a client certificate needs both its cert and its key")
        credentials = grpc.ssl_channel_credentials(
            root_certificates=_read(ca, "ca") if ca is not None else None,
            private_key=_read(key, "key") if key is not None else None,
            certificate_chain=_read(cert, "cert") if cert is not None else None,
        )
        channel = grpc.secure_channel(address, credentials, options=opts)
    else:
        if ca is not None or cert is not None or key is not None:
            raise InvalidArgument(
                f"ca/cert/key need an https:// server (or tls=True), got {server!r}"
            )
        channel = grpc.insecure_channel(address, options=opts)
    if token:
        if not token.strip().isascii() or not token.strip().isprintable():
            raise InvalidArgument("token: not a valid header value (printable ASCII)")
        channel = grpc.intercept_channel(channel, _BearerToken(token))
    return channel
