"""Errors: every failed call raises FirlError with the server's status code and message."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterator
from typing import TypeVar

import grpc

from .v1_stubs import pb

T = TypeVar("T")


class FirlError(Exception):
    """A call the server (or the transport) refused.

    `code` is the gRPC status (`grpc.StatusCode.INVALID_ARGUMENT`, ...), `code_name` its name
    as the service documents it ("INVALID_ARGUMENT"), `message` the server's message, which
    names the offending field for bad input, and `method` the RPC.
    """

    def __init__(self, code: grpc.StatusCode, message: str, method: str = ""):
        self.code = code
        self.message = message
        self.method = method
        where = f" ({method})" if method else ""
        super().__init__(f"{self.code_name}{where}: {message}")

    @property
    def code_name(self) -> str:
        return self.code.name

    @classmethod
    def from_rpc_error(cls, error: grpc.RpcError, method: str = "") -> FirlError:
        code = error.code() if hasattr(error, "code") else grpc.StatusCode.UNKNOWN
        details = error.details() if hasattr(error, "details") else str(error)
        return cls(code or grpc.StatusCode.UNKNOWN, details or "", method)


class FitFailed(Exception):
    """A fit job that ended FAILED or CANCELLED; `job` is its final state, and `report` the
    fit report when the fit ran (a fit the quality gate refused: `report.gate.reasons`)."""

    def __init__(self, job):
        self.job = job
        self.report = job.report if job.HasField("report") else None
        state = pb.JobState.Name(job.state)
        reason = f": {job.error}" if job.error else ""
        super().__init__(f"fit job {job.id} of task {job.task!r} ended {state}{reason}")


def rpc(method: str) -> Callable[[Callable[..., T]], Callable[..., T]]:
    """Turns grpc.RpcError raised by the wrapped call into FirlError naming `method`."""

    def wrap(call: Callable[..., T]) -> Callable[..., T]:
        @functools.wraps(call)
        def wrapped(*args, **kwargs):
            try:
                return call(*args, **kwargs)
            except grpc.RpcError as e:
                raise FirlError.from_rpc_error(e, method) from None

        return wrapped

    return wrap


def stream(method: str, responses: Iterator[T]) -> Iterator[T]:
    """Iterates a server stream, turning grpc.RpcError into FirlError naming `method`."""
    try:
        yield from responses
    except grpc.RpcError as e:
        raise FirlError.from_rpc_error(e, method) from None
