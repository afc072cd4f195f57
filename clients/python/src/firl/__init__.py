"""Python client for the firl skill-library service.

    import firl
    client = firl.Client("127.0.0.1:50051")          # or "https://host:port", token=..., ca=...
    task = client.create_task("my-task", ["open-red", "open-blue"], observation="minimal")

`Client` has typed helpers for every firl.v1 service; `Agent` and `play` run gymnasium
environments through ActStream (`ActSession`) or unary Act calls chaining the server's
session state (`UnarySession`), `AgentWrapper` makes an environment play itself with an
Agent, and `VectorAgent` / `VectorAgentWrapper` drive a `gymnasium.vector` environment with
one ActBatch call per step; `Recorder` turns episodes into demonstrations;
`firl.skills` builds skill specs and weights; `firl.minigrid` is firl's OpenDoors task on
Farama Minigrid with a scripted demonstrator.

Fit jobs come back as `Job`, whose `state` is a `JobState` (an IntEnum: it compares equal to
the proto's ints and prints as its name, "SUCCEEDED"). Every call takes `timeout=` (seconds;
the default is the client's `timeout`). Every exception the package raises is a `FirlError`
(status code and the server's message); its subclasses are also the built-in exceptions
Python code expects: `InvalidArgument` (ValueError), `InvalidArgumentType` (TypeError),
`FailedPrecondition` (RuntimeError), `DeadlineExceeded` (TimeoutError), and `FitFailed`.
"""

from importlib import metadata as _metadata

from . import skills
from .acting import ActSession, UnarySession
from .client import ACTION_MATCHES, LOSSES, ROLLOUT_MODES, Client, fit_config, rollout_policy
from .errors import (
    DeadlineExceeded,
    FailedPrecondition,
    FirlError,
    FitFailed,
    InvalidArgument,
    InvalidArgumentType,
)
from .gym import (
    Agent,
    AgentWrapper,
    EpisodeResult,
    VectorAgent,
    VectorAgentWrapper,
    grid_size_of,
    play,
)
from .jobs import Job, JobState
from .recorder import Recorder, prompt_policy
from .records import Decision, Recording, Step
from .timeouts import DEFAULT_TIMEOUT
from .v1_stubs import pb

try:
    __version__ = _metadata.version("firl")
except _metadata.PackageNotFoundError:  # pragma: no cover - imported without installing
    __version__ = "0+unknown"

__all__ = [
    "ACTION_MATCHES",
    "DEFAULT_TIMEOUT",
    "LOSSES",
    "ROLLOUT_MODES",
    "ActSession",
    "Agent",
    "AgentWrapper",
    "Client",
    "DeadlineExceeded",
    "Decision",
    "EpisodeResult",
    "FailedPrecondition",
    "FirlError",
    "FitFailed",
    "InvalidArgument",
    "InvalidArgumentType",
    "Job",
    "JobState",
    "Recorder",
    "Recording",
    "Step",
    "UnarySession",
    "VectorAgent",
    "VectorAgentWrapper",
    "__version__",
    "fit_config",
    "grid_size_of",
    "pb",
    "play",
    "prompt_policy",
    "rollout_policy",
    "skills",
]
