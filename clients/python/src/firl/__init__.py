"""Python client for the firl skill-library service.

    import firl
    client = firl.Client("127.0.0.1:50051")          # or "https://host:port", token=..., ca=...
    task = client.create_task("my-task", ["open-red", "open-blue"], observation="minimal")

`Client` has typed helpers for every firl.v1 service; `Agent` and `play` run gymnasium
environments through ActStream (`ActSession`) or unary Act calls chaining the server's
session state (`UnarySession`); `Recorder` turns episodes into demonstrations;
`firl.skills` builds skill specs and weights; `firl.minigrid` is firl's OpenDoors task on
Farama Minigrid with a scripted demonstrator. Errors are `FirlError` (status code and the
server's message).
"""

from . import skills
from .acting import ActSession, UnarySession
from .client import Client
from .errors import FirlError, FitFailed
from .gym import Agent, EpisodeResult, grid_size_of, play
from .recorder import Recorder, prompt_policy
from .records import Decision, Recording, Step
from .v1_stubs import pb

__all__ = [
    "ActSession",
    "Agent",
    "Client",
    "Decision",
    "EpisodeResult",
    "FirlError",
    "FitFailed",
    "Recorder",
    "Recording",
    "Step",
    "UnarySession",
    "grid_size_of",
    "pb",
    "play",
    "prompt_policy",
    "skills",
]
