"""Episodes of acting, one request and one reply per environment step: `ActSession` over one
ActStream, `UnarySession` over unary Act calls chaining `session_state`.

For pools whose skills read the door memory or the unseen-cell counts, a MiniGrid client
sends only the 147 image values: the server rebuilds the rest from the images and the actions
it returned (README "Sessions"). It needs the grid side at each episode's start (`grid_size`,
0: 9) and, after a step whose returned action was not the one executed (a person took over,
a wrapper changed it), that action (`executed_action`).

Both report how an episode ended with `end_episode()`, counted for the controller version
that acted in it once per episode id (README "Outcomes and rollout").
"""

from __future__ import annotations

import queue
import uuid
from collections.abc import Iterator
from types import TracebackType
from typing import Protocol

import grpc

from .errors import DeadlineExceeded, FailedPrecondition, FirlError
from .records import Decision, Values, count, observation_message
from .timeouts import DEFAULT_TIMEOUT, Timeout
from .v1_stubs import pb
from .v1_stubs import rpc as stubs


class UnaryActing(Protocol):
    """What a `UnarySession` calls: `Client`'s Act and ReportEpisode (a protocol, so this
    module does not import the client that imports it)."""

    def act(
        self,
        task: str,
        observation: Values,
        minimal: Values = (),
        features: Values = (),
        *,
        controller_version: int = 0,
        session_state: bytes = b"",
        grid_size: int = 0,
        executed_action: int | None = None,
        episode_id: str = "",
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> Decision: ...

    def report_episode(
        self,
        task: str,
        controller_version: int,
        episode_id: str,
        *,
        success: bool,
        total_return: float,
        steps: int,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.ReportEpisodeResponse: ...


def _executed(executed_action: int | None) -> int | None:
    return None if executed_action is None else count(executed_action, "executed_action")


def new_episode_id() -> str:
    """A fresh episode id (passes the server's name rule)."""
    return f"ep-{uuid.uuid4().hex}"


def _episode_end(
    success: bool,
    total_return: float,
    steps: int,
    episode_id: str = "",
    executed_action: int | None = None,
    reward: float | None = None,
) -> pb.EpisodeEnd:
    end = pb.EpisodeEnd(
        episode_id=episode_id,
        success=bool(success),
        total_return=float(total_return),
        steps=count(steps, "steps"),
    )
    executed = _executed(executed_action)
    if executed is not None:
        end.executed_action = executed
    if reward is not None:
        end.reward = float(reward)
    return end


class ActSession:
    """A bidirectional ActStream on one task, kept open across episodes.

    `step()` sends one observation and waits for its decision. Mark the first step of every
    episode with `episode_start=True`: the server switches to the task's current controller
    only there (during a canary rollout: the version the episode's id picks) and starts the
    episode's record afresh, in a grid of side `grid_size`. `end_episode()` reports how the
    episode ended; the next step starts a new one. A server error ends the session
    (FirlError); open a new one to go on. `timeout` (seconds; None: none) bounds the whole
    stream, not each step: once it has passed, the next step raises DeadlineExceeded. Use
    it as a context manager, or `close()` it.
    """

    def __init__(
        self, acting_stub: stubs.ActingStub, task: str, *, timeout: float | None = None
    ) -> None:
        self.task = task
        self.timeout = timeout
        # Requests for the stream; None ends it.
        self._requests: queue.SimpleQueue[pb.ActStreamRequest | None] = queue.SimpleQueue()
        self._replies = acting_stub.ActStream(self._outgoing(), timeout=timeout)
        self._sent = 0
        self._closed = False
        self._ended = False
        # (demonstration id, refusal) of the correction the last end_episode() kept.
        self.last_correction: tuple[int, str] = (0, "")

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"<ActSession task={self.task!r} {state}, {self._sent} messages sent>"

    @property
    def closed(self) -> bool:
        """Whether the stream has ended (`close()`, or a server error)."""
        return self._closed

    def _outgoing(self) -> Iterator[pb.ActStreamRequest]:
        while True:
            request = self._requests.get()
            if request is None:
                return
            yield request

    def step(
        self,
        observation: Values,
        minimal: Values = (),
        features: Values = (),
        *,
        episode_start: bool = False,
        grid_size: int = 0,
        executed_action: int | None = None,
        episode_id: str = "",
        reward: float | None = None,
    ) -> Decision:
        """The decision for one raw observation (what the pool's skills read) with its
        minimal observation s^m and features. `grid_size` and `episode_id` go with episode
        starts (the session's first step and the one after `end_episode()` are ones; without
        an id the server numbers the session's episodes); `executed_action` is the action
        executed after the previous step when it was not the one returned (None: the
        returned one) and `reward` what that step earned (kept for a correction
        demonstration when a person took over: README "Corrections")."""
        if self._closed:
            raise FailedPrecondition("step: the ActStream session is closed")
        message = observation_message(observation, minimal, features)
        episode_start = episode_start or self._sent == 0 or self._ended
        request = pb.ActStreamRequest(
            # The task goes with the first message (required) and every episode start
            # (harmless, and it keeps each episode's messages self-describing in traces).
            task=self.task if episode_start else "",
            observation=message,
            episode_start=episode_start,
            grid_size=count(grid_size, "grid_size") if episode_start else 0,
            episode_id=episode_id if episode_start else "",
        )
        executed = _executed(executed_action)
        if executed is not None and not episode_start:
            request.executed_action = executed
        if reward is not None and not episode_start:
            request.reward = float(reward)
        self._ended = False
        return Decision.from_message(self._exchange(request))

    def end_episode(
        self,
        *,
        success: bool,
        total_return: float,
        steps: int,
        episode_id: str = "",
        executed_action: int | None = None,
        reward: float | None = None,
    ) -> bool:
        """Reports how the episode in progress ended (counted for the version that acted in
        it; `episode_id` empty: the one its first step gave, else the server's own), with the
        last step's `executed_action` (when a person took over) and `reward`; returns False
        when its id had been counted already. After a takeover in a successful episode the
        server keeps a correction demonstration: its id (or why it was refused) is in
        `last_correction`. The next step starts a new episode."""
        if self._closed:
            raise FailedPrecondition("end_episode: the ActStream session is closed")
        if self._sent == 0 or self._ended:
            raise FailedPrecondition("end_episode: no episode is in progress")
        request = pb.ActStreamRequest(
            episode_end=_episode_end(
                success, total_return, steps, episode_id, executed_action, reward
            )
        )
        reply = self._exchange(request)
        self._ended = True
        self.last_correction = (reply.correction_demo_id, reply.correction_refused)
        return reply.episode_recorded

    def _exchange(self, request: pb.ActStreamRequest) -> pb.ActResponse:
        self._requests.put(request)
        self._sent += 1
        try:
            reply = next(self._replies)
        except grpc.RpcError as e:
            self.close()
            error = FirlError.from_rpc_error(e, "ActStream", self.timeout)
            if isinstance(error, DeadlineExceeded) and self.timeout is not None:
                error = DeadlineExceeded(
                    f"the session's timeout of {self.timeout:g} s passed, which ends its "
                    "stream: open a new session to go on",
                    "ActStream",
                    self.timeout,
                )
            raise error from None
        except StopIteration:
            self.close()
            raise FirlError(
                grpc.StatusCode.UNAVAILABLE, "the server ended the ActStream session", "ActStream"
            ) from None
        return reply

    def close(self) -> None:
        """Ends the request stream and waits for the server to end the call; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._requests.put(None)
        try:
            for _ in self._replies:
                pass
        except grpc.RpcError:
            pass  # the call had already failed; step() reported it

    def __enter__(self) -> ActSession:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


class UnarySession:
    """Episodes over unary Act calls, with `step()` as ActSession's: each step sends the
    `session_state` the previous step's reply returned (none at an episode start), so the
    server, which keeps nothing between Act calls, can still compute the record of pools that
    read one. Like ActStream, an episode keeps the controller version its first step got
    (`controller_version`, 0: the task's current one at each episode start, or during a
    canary rollout the one the episode's id picks). Each episode has an id (`episode_id` at
    its start, else a fresh one) that `end_episode()` reports under. Steps may go through
    any server of a fleet sharing the store: the state travels with them. `timeout` is each
    call's (default: the client's)."""

    def __init__(
        self,
        client: UnaryActing,
        task: str,
        controller_version: int = 0,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> None:
        self.client = client
        self.task = task
        self.controller_version = count(controller_version, "controller_version")
        self.timeout = timeout
        self._state: bytes | None = None  # None: the next step starts an episode
        self._episode_version = 0
        self.episode_id = ""

    def __repr__(self) -> str:
        return (
            f"<UnarySession task={self.task!r} controller_version={self.controller_version} "
            f"episode_id={self.episode_id!r}>"
        )

    def step(
        self,
        observation: Values,
        minimal: Values = (),
        features: Values = (),
        *,
        episode_start: bool = False,
        grid_size: int = 0,
        executed_action: int | None = None,
        episode_id: str = "",
        reward: float | None = None,
    ) -> Decision:
        """As `ActSession.step`; `reward` is accepted and ignored (corrections are kept by
        ActStream sessions only)."""
        starting = episode_start or self._state is None
        if starting:
            self.episode_id = episode_id or new_episode_id()
        decision = self.client.act(
            self.task,
            observation,
            minimal,
            features,
            controller_version=self.controller_version if starting else self._episode_version,
            session_state=b"" if starting or self._state is None else self._state,
            grid_size=grid_size if starting else 0,
            executed_action=None if starting else executed_action,
            episode_id=self.episode_id,
            timeout=self.timeout,
        )
        self._state = decision.session_state
        self._episode_version = decision.controller_version
        return decision

    def end_episode(
        self,
        *,
        success: bool,
        total_return: float,
        steps: int,
        episode_id: str = "",
        executed_action: int | None = None,
        reward: float | None = None,
    ) -> bool:
        """Reports how the episode ended (ReportEpisode, for the version its steps got);
        returns False when its id had been counted already. The next step starts a new
        episode. (`executed_action` and `reward` are accepted for ActSession's signature;
        unary sessions keep no corrections.)"""
        if self._state is None or not self._episode_version:
            raise FailedPrecondition("end_episode: no episode is in progress")
        reply = self.client.report_episode(
            self.task,
            self._episode_version,
            episode_id or self.episode_id,
            success=success,
            total_return=total_return,
            steps=steps,
            timeout=self.timeout,
        )
        self._state = None
        return reply.recorded

    def close(self) -> None:
        """Nothing to release (no call stays open); the next step starts an episode."""
        self._state = None

    def __enter__(self) -> UnarySession:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()
