"""Episodes of acting, one request and one reply per environment step: `ActSession` over one
ActStream, `UnarySession` over unary Act calls chaining `session_state`.

For pools whose skills read the door memory or the unseen-cell counts, a MiniGrid client
sends only the 147 image values: the server rebuilds the rest from the images and the actions
it returned (README "Sessions"). It needs the grid side at each episode's start (`grid_size`,
0: 9) and, after a step whose returned action was not the one executed (a person took over,
a wrapper changed it), that action (`executed_action`).
"""

from __future__ import annotations

import queue

import grpc

from .errors import FirlError
from .records import Decision, count, observation_message
from .v1_stubs import pb

_END = object()


def _executed(executed_action) -> int | None:
    return None if executed_action is None else count(executed_action, "executed_action")


class ActSession:
    """A bidirectional ActStream on one task, kept open across episodes.

    `step()` sends one observation and waits for its decision. Mark the first step of every
    episode with `episode_start=True`: the server switches to the task's current controller
    only there and starts the episode's record afresh, in a grid of side `grid_size`.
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
        self,
        observation,
        minimal=(),
        features=(),
        *,
        episode_start: bool = False,
        grid_size: int = 0,
        executed_action: int | None = None,
    ) -> Decision:
        """The decision for one raw observation (what the pool's skills read) with its
        minimal observation s^m and features. `grid_size` goes with episode starts (the
        session's first step is one); `executed_action` is the action executed after the
        previous step when it was not the one returned (None: the returned one)."""
        if self._closed:
            raise RuntimeError("step: the ActStream session is closed")
        message = observation_message(observation, minimal, features)
        episode_start = episode_start or self._sent == 0
        request = pb.ActStreamRequest(
            # The task goes with the first message (required) and every episode start
            # (harmless, and it keeps each episode's messages self-describing in traces).
            task=self.task if episode_start else "",
            observation=message,
            episode_start=episode_start,
            grid_size=count(grid_size, "grid_size") if episode_start else 0,
        )
        executed = _executed(executed_action)
        if executed is not None and not episode_start:
            request.executed_action = executed
        self._requests.put(request)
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


class UnarySession:
    """Episodes over unary Act calls, with `step()` as ActSession's: each step sends the
    `session_state` the previous step's reply returned (none at an episode start), so the
    server, which keeps nothing between Act calls, can still compute the record of pools that
    read one. Like ActStream, an episode keeps the controller version its first step got
    (`controller_version`, 0: the task's current one at each episode start). Steps may go
    through any server of a fleet sharing the store: the state travels with them."""

    def __init__(self, client, task: str, controller_version: int = 0):
        self.client = client
        self.task = task
        self.controller_version = count(controller_version, "controller_version")
        self._state: bytes | None = None  # None: the next step starts an episode
        self._episode_version = 0

    def step(
        self,
        observation,
        minimal=(),
        features=(),
        *,
        episode_start: bool = False,
        grid_size: int = 0,
        executed_action: int | None = None,
    ) -> Decision:
        starting = episode_start or self._state is None
        decision = self.client.act(
            self.task,
            observation,
            minimal,
            features,
            controller_version=self.controller_version if starting else self._episode_version,
            session_state=b"" if starting else self._state,
            grid_size=grid_size if starting else 0,
            executed_action=None if starting else executed_action,
        )
        self._state = decision.session_state
        self._episode_version = decision.controller_version
        return decision

    def close(self) -> None:
        """Nothing to release (no call stays open); the next step starts an episode."""
        self._state = None

    def __enter__(self) -> UnarySession:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
