"""ActSession: one ActStream, one request and one reply per environment step."""

from __future__ import annotations

import queue

import grpc

from .errors import FirlError
from .records import Decision, observation_message
from .v1_stubs import pb

_END = object()


class ActSession:
    """A bidirectional ActStream on one task, kept open across episodes.

    `step()` sends one observation and waits for its decision. Mark the first step of every
    episode with `episode_start=True`: the server switches to the task's current controller
    only there (and, for skills that need history, starts the episode's record afresh).
    A server error ends the session (FirlError); open a new one to go on.
    """

    def __init__(self, acting_stub, task: str):
        self.task = task
        self._requests: queue.SimpleQueue = queue.SimpleQueue()
        self._replies = acting_stub.ActStream(self._outgoing())
        self._sent = 0
        self._closed = False

    def _outgoing(self):
        while True:
            request = self._requests.get()
            if request is _END:
                return
            yield request

    def step(
        self, observation, minimal=(), features=(), *, episode_start: bool = False
    ) -> Decision:
        """The decision for one raw observation (what the pool's skills read) with its
        minimal observation s^m and features."""
        if self._closed:
            raise RuntimeError("step: the ActStream session is closed")
        message = observation_message(observation, minimal, features)
        # The task goes with the first message (required) and every episode start (harmless,
        # and it keeps each episode's messages self-describing in server traces).
        named = self._sent == 0 or episode_start
        self._requests.put(
            pb.ActStreamRequest(
                task=self.task if named else "", observation=message, episode_start=episode_start
            )
        )
        self._sent += 1
        try:
            reply = next(self._replies)
        except grpc.RpcError as e:
            self.close()
            raise FirlError.from_rpc_error(e, "ActStream") from None
        except StopIteration:
            self.close()
            raise FirlError(
                grpc.StatusCode.UNAVAILABLE, "the server ended the ActStream session", "ActStream"
            ) from None
        return Decision.from_message(reply)

    def close(self) -> None:
        """Ends the request stream and waits for the server to end the call; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._requests.put(_END)
        try:
            for _ in self._replies:
                pass
        except grpc.RpcError:
            pass  # the call had already failed; step() reported it

    def __enter__(self) -> ActSession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
