"""Errors: every exception the package raises is a `FirlError`.

A failed call raises FirlError with the server's status code and message. The package's own
checks raise subclasses that are also the built-in exception a Python caller expects, so
either `except firl.FirlError` or the built-in catches them:

- `InvalidArgument` (also a ValueError): a value refused, before sending or by the server
  (INVALID_ARGUMENT).
- `InvalidArgumentType` (also a TypeError): a value of the wrong type, refused before sending.
- `FailedPrecondition` (also a RuntimeError): a call out of order (a closed session, an
  episode end with no episode in progress), or the server's FAILED_PRECONDITION.
- `DeadlineExceeded` (also a TimeoutError): a call's `timeout` passed before the server
  answered (DEADLINE_EXCEEDED).
- `FitFailed`: a fit job that ended FAILED or CANCELLED.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterable, Iterator
from typing import Any, ClassVar, TypeVar

import grpc

from .jobs import Job, JobState
from .v1_stubs import pb

T = TypeVar("T")

__all__ = [
    "DeadlineExceeded",
    "FailedPrecondition",
    "FirlError",
    "FitFailed",
    "InvalidArgument",
    "InvalidArgumentType",
]


def _rebuild(cls: type[FirlError], args: tuple[Any, ...], state: dict[str, Any]) -> FirlError:
    """Unpickles a FirlError of any subclass (their constructors differ)."""
    error = cls.__new__(cls)
    Exception.__init__(error, *args)
    error.__dict__.update(state)
    return error


class FirlError(Exception):
    """A call the server (or the transport) refused, or anything else the package raises.

    `code` is the gRPC status (`grpc.StatusCode.INVALID_ARGUMENT`, ...), `code_name` its name
    as the service documents it ("INVALID_ARGUMENT"), `message` the server's message, which
    names the offending field for bad input, and `method` the RPC ("" for errors raised
    before any call). `str()` is "CODE (Method): message", or the message alone without a
    method. Errors pickle (e.g. from a worker process).
    """

    code: grpc.StatusCode
    message: str
    method: str

    def __init__(self, code: grpc.StatusCode, message: str, method: str = "") -> None:
        self.code = code
        self.message = message
        self.method = method
        where = f" ({method})" if method else ""
        super().__init__(f"{self.code_name}{where}: {message}" if method else message)

    @property
    def code_name(self) -> str:
        """The status code's name, e.g. "NOT_FOUND"."""
        return str(self.code.name)

    def __repr__(self) -> str:
        where = f", method={self.method!r}" if self.method else ""
        return f"{type(self).__name__}({self.code_name}, {self.message!r}{where})"

    def __reduce__(self) -> tuple[Any, ...]:
        return (_rebuild, (type(self), self.args, dict(self.__dict__)))

    @classmethod
    def from_rpc_error(
        cls, error: grpc.RpcError, method: str = "", timeout: float | None = None
    ) -> FirlError:
        """The FirlError for a failed call: `InvalidArgument`, `FailedPrecondition` or
        `DeadlineExceeded` for those codes (`timeout`: the call's, named in the message),
        else FirlError."""
        # A grpc.RpcError that is also a grpc.Call has code() and details(); others do not.
        code_of, details_of = getattr(error, "code", None), getattr(error, "details", None)
        code = code_of() if callable(code_of) else None
        if not isinstance(code, grpc.StatusCode):
            code = grpc.StatusCode.UNKNOWN
        details = details_of() if callable(details_of) else str(error)
        if code == grpc.StatusCode.DEADLINE_EXCEEDED:
            return DeadlineExceeded.of_call(method, timeout, details or "")
        if code == grpc.StatusCode.INVALID_ARGUMENT:
            return InvalidArgument(details or "", method)
        if code == grpc.StatusCode.FAILED_PRECONDITION:
            return FailedPrecondition(details or "", method)
        return FirlError(code, details or "", method)


class InvalidArgument(FirlError, ValueError):
    """A value refused: by the client before sending (`method` "", the message names the
    argument, e.g. "steps[1].observation[2]: nan is not a finite number") or by the server
    (INVALID_ARGUMENT, its message naming the field). Also a ValueError."""

    default_code: ClassVar[grpc.StatusCode] = grpc.StatusCode.INVALID_ARGUMENT

    def __init__(self, message: str, method: str = "") -> None:
        super().__init__(self.default_code, message, method)


class InvalidArgumentType(FirlError, TypeError):
    """A value of the wrong type, refused before sending (code INVALID_ARGUMENT, as the
    server would say). Also a TypeError."""

    def __init__(self, message: str, method: str = "") -> None:
        super().__init__(grpc.StatusCode.INVALID_ARGUMENT, message, method)


class FailedPrecondition(FirlError, RuntimeError):
    """A call out of order: on a closed session, an episode end with no episode in
    progress, a recorder step before reset (`method` ""), or the server's
    FAILED_PRECONDITION (e.g. acting on a task with no controller). Also a RuntimeError."""

    def __init__(self, message: str, method: str = "") -> None:
        super().__init__(grpc.StatusCode.FAILED_PRECONDITION, message, method)


class DeadlineExceeded(FirlError, TimeoutError):
    """The call's deadline (`timeout` seconds, the call's `timeout=` or the client's default)
    passed before the server answered: code DEADLINE_EXCEEDED. The server may still carry out
    a call that reached it (a fit goes on: `Client.cancel_job` stops it). Also a
    TimeoutError."""

    timeout: float | None

    def __init__(self, message: str, method: str = "", timeout: float | None = None) -> None:
        super().__init__(grpc.StatusCode.DEADLINE_EXCEEDED, message, method)
        self.timeout = timeout

    @classmethod
    def of_call(cls, method: str, timeout: float | None, details: str = "") -> DeadlineExceeded:
        """The error of call `method` whose `timeout` passed (`details`: grpc's words)."""
        within = f" within the timeout of {timeout:g} s" if timeout is not None else ""
        grpc_says = f" (grpc: {details})" if details else ""
        return cls(f"the server did not answer{within}{grpc_says}", method, timeout)


class FitFailed(FirlError):
    """A fit job that ended FAILED (code ABORTED) or CANCELLED (code CANCELLED). `job` is its
    final state (a `firl.Job`), and `report` the fit report when the fit ran (a fit the quality
    gate refused: `report.gate.reasons`), else None."""

    job: Job
    report: pb.FitReport | None

    def __init__(self, job: Job | pb.Job) -> None:
        final = Job.from_message(job) if isinstance(job, pb.Job) else job
        self.job = final
        self.report = final.report
        state = f"JOB_STATE_{final.state.name}"  # the proto's name, as the service logs it
        reason = f": {final.error}" if final.error else ""
        cancelled = final.state == JobState.CANCELLED
        code = grpc.StatusCode.CANCELLED if cancelled else grpc.StatusCode.ABORTED
        super().__init__(code, f"fit job {final.id} of task {final.task!r} ended {state}{reason}")


@contextlib.contextmanager
def translated(method: str, timeout: float | None = None) -> Iterator[None]:
    """Turns grpc.RpcError raised in the block into FirlError naming `method` (and the call's
    `timeout` when its deadline passed)."""
    try:
        yield
    except grpc.RpcError as e:
        raise FirlError.from_rpc_error(e, method, timeout) from None


def stream(method: str, responses: Iterable[T], timeout: float | None = None) -> Iterator[T]:
    """Iterates a server stream, turning grpc.RpcError into FirlError naming `method`."""
    with translated(method, timeout):
        yield from responses
