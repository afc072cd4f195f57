"""Client: typed helpers over the firl.v1 services (skills, tasks, demonstrations, fits,
acting), on one channel with an optional bearer token and TLS.

Every call method takes `timeout=`: seconds before the call gives up with
`firl.DeadlineExceeded` (None: no deadline; left out: the client's `timeout`, itself None by
default). Failed calls raise `firl.FirlError` with the server's status code and message.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Iterator, Mapping, Sequence
from types import TracebackType
from typing import Any, Literal, Protocol, TypeAlias, TypeVar, overload

import grpc
import numpy as np
from google.protobuf.message import Message

from . import skills as specs
from .acting import ActSession, UnarySession
from .channel import PathLike, open_channel
from .errors import (
    DeadlineExceeded,
    FailedPrecondition,
    FirlError,
    FitFailed,
    InvalidArgument,
    InvalidArgumentType,
    stream,
    translated,
)
from .jobs import Job, JobState
from .records import Decision, Step, StepLike, Values, count, observation_message
from .timeouts import DEFAULT_TIMEOUT, Timeout, check_timeout
from .v1_stubs import pb
from .v1_stubs import rpc as stubs

DEFAULT_SERVER = "127.0.0.1:50051"
# Bytes of weights per PutSkill message and of steps per demonstration chunk: well under the
# server's default 4 MiB message limit.
WEIGHTS_CHUNK_BYTES = 1 << 20
DEMO_CHUNK_BYTES = 1 << 20
# The states a job ends in (the proto's ints; JobState members compare equal to them).
FINISHED = (pb.JOB_STATE_SUCCEEDED, pb.JOB_STATE_FAILED, pb.JOB_STATE_CANCELLED)

# A pool entry: a skill name (following its latest version), a (name, version) pair or a
# SkillRef.
SkillRefLike: TypeAlias = str | tuple[str, int] | pb.SkillRef
# What a controller reads: "minimal" (s^m), "full", feature names, a maximum number of
# automatic features, or the ObservationSelection itself.
ObservationChoice: TypeAlias = str | int | Sequence[str] | pb.ObservationSelection
# A FitConfig or its fields as a dict (enums by name: see LOSSES and ACTION_MATCHES).
FitChoice: TypeAlias = pb.FitConfig | Mapping[str, Any] | None
# A RolloutPolicy, its mode's name, or its fields as a dict (see rollout_policy).
RolloutChoice: TypeAlias = pb.RolloutPolicy | str | Mapping[str, Any] | None

M = TypeVar("M", bound=Message)
Req = TypeVar("Req", contravariant=True)
Resp = TypeVar("Resp", covariant=True)


class _Rpc(Protocol[Req, Resp]):
    """A stub's method: grpc's unary-unary or stream-unary multi-callable."""

    def __call__(self, request: Req, /, *, timeout: float | None = None) -> Resp: ...


# The names each enum field of a task spec takes, as the firl CLI's flags and task-spec files
# spell them (`firl task create --loss plain`, src/cli/task_spec.rs), then the proto's own
# names; the enum's values (e.g. firl.pb.LOSS_PLAIN) are accepted too.
LOSSES: Mapping[str, int] = {
    "plain": pb.LOSS_PLAIN,
    "reward": pb.LOSS_REWARD_AUGMENTED,
    "positive-reward": pb.LOSS_POSITIVE_REWARD,
    "return-to-go": pb.LOSS_RETURN_TO_GO,
    **dict(pb.Loss.items()),
}
ACTION_MATCHES: Mapping[str, int] = {
    "automatic": pb.ACTION_MATCH_UNSPECIFIED,
    "threshold": pb.ACTION_MATCH_THRESHOLD,
    "graded": pb.ACTION_MATCH_GRADED,
    **dict(pb.ActionMatch.items()),
}
ROLLOUT_MODES: Mapping[str, int] = {
    "immediate": pb.ROLLOUT_MODE_IMMEDIATE,
    "canary": pb.ROLLOUT_MODE_CANARY,
    "shadow": pb.ROLLOUT_MODE_SHADOW,
    **dict(pb.RolloutMode.items()),
}


def enum_value(what: str, value: object, names: Mapping[str, int]) -> int:
    """The enum value `value` names (one of `names`, or one of their values), refusing
    anything else with the accepted names (naming `what`)."""
    if isinstance(value, str) and value in names:
        return names[value]
    if (
        isinstance(value, (int, np.integer))
        and not isinstance(value, bool)
        and int(value) in names.values()
    ):
        return int(value)
    accepted = ", ".join(repr(n) for n in names)
    raise InvalidArgument(f"{what}: {value!r} is not one of {accepted} (or their enum values)")


def _message(cls: type[M], fields: Mapping[str, Any], what: str) -> M:
    """cls(**fields), refusing unknown fields and bad values naming the field (`what`.name)."""
    known = [f.name for f in cls.DESCRIPTOR.fields]
    for name, value in fields.items():
        if name not in known:
            raise InvalidArgument(
                f"{what}: {cls.DESCRIPTOR.name} has no field {name!r} (it has {', '.join(known)})"
            )
        try:
            cls(**{name: value})
        except ValueError as e:
            raise InvalidArgument(f"{what}.{name}: {value!r}: {e}") from None
        except TypeError as e:
            raise InvalidArgumentType(f"{what}.{name}: {value!r}: {e}") from None
    return cls(**fields)


def _skill_ref(entry: SkillRefLike, k: int = 0) -> pb.SkillRef:
    """A pool entry from a name (following the latest version), a (name, version) pair or a
    SkillRef."""
    if isinstance(entry, pb.SkillRef):
        return entry
    if isinstance(entry, str):
        return pb.SkillRef(name=entry, version=0)
    if isinstance(entry, (tuple, list)) and len(entry) == 2 and isinstance(entry[0], str):
        name, version = entry
        return pb.SkillRef(name=name, version=count(version, f"pool[{k}].version"))
    raise InvalidArgumentType(
        f"pool[{k}]: expected a skill name, a (name, version) pair or a SkillRef, got {entry!r}"
    )


def _selection(observation: ObservationChoice) -> pb.ObservationSelection:
    """What a controller reads: "minimal" (s^m), "full", a list of feature names, or an int
    (features chosen automatically, at most that many)."""
    if isinstance(observation, pb.ObservationSelection):
        return observation
    if observation == "minimal":
        return pb.ObservationSelection(minimal=True)
    if observation == "full":
        return pb.ObservationSelection(full=True)
    if isinstance(observation, int) and not isinstance(observation, bool):
        return pb.ObservationSelection(automatic_max_features=observation)
    if isinstance(observation, (list, tuple)) and all(isinstance(n, str) for n in observation):
        return pb.ObservationSelection(features=pb.FeatureNames(names=list(observation)))
    raise InvalidArgument(
        f"observation: expected 'minimal', 'full', a list of feature names or a maximum "
        f"number of automatic features, got {observation!r}"
    )


def fit_config(fit: FitChoice) -> pb.FitConfig | None:
    """A FitConfig from its fields as a dict, e.g. {"loss": "plain", "seed": 1,
    "max_epochs": 500, "gate": {"min_coverage": 0.4}}, or the message itself; unset fields
    take the server's defaults. `loss` is one of LOSSES ("plain", "reward",
    "positive-reward", "return-to-go", as `firl task create --loss` takes them, or the
    proto's LOSS_* names), `action_match` one of ACTION_MATCHES ("automatic", "threshold",
    "graded", or ACTION_MATCH_*)."""
    if fit is None or isinstance(fit, pb.FitConfig):
        return fit
    if not isinstance(fit, Mapping):
        raise InvalidArgumentType(f"fit: expected a FitConfig or a dict of its fields, got {fit!r}")
    fields = dict(fit)
    if "loss" in fields:
        fields["loss"] = enum_value("fit.loss", fields["loss"], LOSSES)
    if "action_match" in fields:
        fields["action_match"] = enum_value(
            "fit.action_match", fields["action_match"], ACTION_MATCHES
        )
    return _message(pb.FitConfig, fields, "fit")


def rollout_policy(rollout: RolloutChoice) -> pb.RolloutPolicy | None:
    """A RolloutPolicy from "immediate" / "canary" / "shadow" (or the proto's ROLLOUT_MODE_*
    names), a dict of its fields (mode by name, e.g. {"mode": "canary", "canary_share": 0.2,
    "min_episodes": 50}) or the message itself; unset fields take the server's defaults."""
    if rollout is None or isinstance(rollout, pb.RolloutPolicy):
        return rollout
    if isinstance(rollout, str):
        rollout = {"mode": rollout}
    if not isinstance(rollout, Mapping):
        raise InvalidArgumentType(
            f"rollout: expected a mode's name, a dict of RolloutPolicy's fields or a "
            f"RolloutPolicy, got {rollout!r}"
        )
    fields = dict(rollout)
    fields["mode"] = enum_value("rollout.mode", fields.get("mode", "immediate"), ROLLOUT_MODES)
    return _message(pb.RolloutPolicy, fields, "rollout")


class Client:
    """A connection to a firl server; close it when done (`with firl.Client(...) as
    client:` does).

    `server` is "host:port" (plaintext, unless `tls`), "http://host:port" or
    "https://host:port". `token` is sent as `authorization: Bearer <token>` on every call
    (default: the FIRL_TOKEN environment variable, as firl's own clients read it). For TLS,
    `ca` is the PEM file of the CA that signed the server's certificate (default: the system's
    roots) and `cert`/`key` a client certificate for servers that require one. `options` are
    extra grpc channel options.

    `timeout` is the default deadline, in seconds, of every call that answers once (unary
    calls and uploads; None: no deadline): past it the call raises `firl.DeadlineExceeded`.
    Each call method's `timeout=` overrides it for that call (None: no deadline). Calls that
    last as long as their work does have no default deadline: `watch`/`fit` (the wait for a
    fit job to end) and `session` (an ActStream kept open across episodes) take their own
    `timeout=`.

    The typed helpers return the proto's messages (`firl.pb`), except fit jobs (`firl.Job`)
    and decisions (`firl.Decision`); the raw stubs are `skills`, `tasks`, `demos`, `fits`
    and `acting`.
    """

    def __init__(
        self,
        server: str = DEFAULT_SERVER,
        *,
        token: str | None = None,
        tls: bool = False,
        ca: PathLike | None = None,
        cert: PathLike | None = None,
        key: PathLike | None = None,
        options: Sequence[tuple[str, Any]] = (),
        timeout: float | None = None,
    ) -> None:
        if token is None:
            token = os.environ.get("FIRL_TOKEN") or None
        self.server = server
        self.timeout = check_timeout(timeout)
        self._channel = open_channel(
            server, token=token, tls=tls, ca=ca, cert=cert, key=key, options=options
        )
        self._closed = False
        self.skills = stubs.SkillsStub(self._channel)
        self.tasks = stubs.TasksStub(self._channel)
        self.demos = stubs.DemonstrationsStub(self._channel)
        self.fits = stubs.FitsStub(self._channel)
        self.acting = stubs.ActingStub(self._channel)

    def __repr__(self) -> str:
        timeout = f", timeout={self.timeout:g}" if self.timeout is not None else ""
        closed = " (closed)" if self._closed else ""
        return f"Client({self.server!r}{timeout}){closed}"

    def _check_open(self) -> None:
        if self._closed:
            raise FailedPrecondition(f"the client of {self.server} is closed")

    def _deadline(self, timeout: Timeout) -> float | None:
        """A call's timeout in seconds: its own, or the client's default (and a refusal on
        a closed client, where grpc would raise a bare ValueError)."""
        self._check_open()
        if timeout is DEFAULT_TIMEOUT:
            return self.timeout
        return check_timeout(timeout)

    def _call(self, method: str, rpc: _Rpc[Req, Resp], request: Req, timeout: Timeout) -> Resp:
        """One call of `rpc` (the stub's `method`) with `request` (for client streams, the
        iterator of its messages) under `timeout` (its own, or the client's default; see
        `_deadline`), grpc.RpcError raised as FirlError naming `method` and the deadline.
        Every RPC of the typed helpers goes through here."""
        t = self._deadline(timeout)
        with translated(method, t):
            return rpc(request, timeout=t)

    # ------------------------------------------------------------------ connection

    def close(self) -> None:
        """Closes the channel (idempotent); calls after it fail."""
        if not self._closed:
            self._closed = True
            self._channel.close()

    @property
    def closed(self) -> bool:
        """Whether `close()` was called (or the `with` block ended)."""
        return self._closed

    def __enter__(self) -> Client:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()

    def wait_ready(self, timeout: float = 10.0) -> None:
        """Blocks until the channel is connected; FirlError UNAVAILABLE after `timeout` s."""
        try:
            grpc.channel_ready_future(self._channel).result(timeout=timeout)
        except grpc.FutureTimeoutError:
            raise FirlError(
                grpc.StatusCode.UNAVAILABLE,
                f"no firl server answered at {self.server} in {timeout} s",
            ) from None

    def ping(self, *, timeout: Timeout = DEFAULT_TIMEOUT) -> None:
        """A round trip to the server (Ping)."""
        self._call("Ping", self.acting.Ping, pb.PingRequest(), timeout)

    # ------------------------------------------------------------------ skills

    def put_skill(
        self,
        name: str,
        weights: specs.Weights,
        observation: pb.ObservationSpec,
        action: pb.ActionSpec,
        *,
        description: str = "",
        labels: Mapping[str, str] | None = None,
        sizes: Sequence[int] = (),
        breaking_change: bool = False,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion:
        """Uploads a new version of skill `name` (manifest, then the weights in chunks; the
        server checks them against their SHA-256). Returns the stored version."""
        network = pb.NetworkConfig()
        network.CopyFrom(weights.network)
        if sizes:
            network.sizes[:] = [count(s, f"sizes[{k}]") for k, s in enumerate(sizes)]
        manifest = pb.SkillManifest(
            name=name,
            description=description,
            labels=dict(labels or {}),
            observation=observation,
            action=action,
            network=network,
            weights_format=weights.format,
            weights_sha256=hashlib.sha256(weights.data).hexdigest(),
            breaking_change=breaking_change,
        )

        def messages() -> Iterator[pb.PutSkillRequest]:
            yield pb.PutSkillRequest(manifest=manifest)
            for at in range(0, len(weights.data), WEIGHTS_CHUNK_BYTES):
                yield pb.PutSkillRequest(weights_chunk=weights.data[at : at + WEIGHTS_CHUNK_BYTES])

        return self._call("PutSkill", self.skills.PutSkill, messages(), timeout)

    def put_sb3_skill(
        self,
        name: str,
        model: Any,
        *,
        vec_normalize: Any | None | Literal[False] = None,
        observation: pb.ObservationSpec | None = None,
        action: pb.ActionSpec | None = None,
        description: str = "",
        labels: Mapping[str, str] | None = None,
        sizes: Sequence[int] = (),
        breaking_change: bool = False,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion:
        """Uploads a Stable-Baselines3 model's policy as it is (PPO, A2C, SAC, TD3, DQN with
        an MlpPolicy). Observation and action specs default to the model's spaces (a raw
        `box`); pass `observation=firl.skills.minigrid(scale=[1])` e.g. for a policy trained
        on MiniGrid's raw image. The other arguments are `put_skill`'s. Needs torch and
        stable-baselines3.

        A model trained under `VecNormalize`: its observation statistics and clip become the
        skill's normalisation (`firl.skills.vec_normalize_spec`), so clients send raw
        observations and the skill acts as `model.predict(venv.normalize_obs(raw))`. Pass the
        VecNormalize as `vec_normalize=` (e.g. `VecNormalize.load(path, venv)` next to
        `PPO.load`); left out, the one among `model.get_env()`'s wrappers is used when there
        is one; `vec_normalize=False` uploads a raw box even then. Not with `observation=`."""
        if vec_normalize is not None and vec_normalize is not False and observation is not None:
            raise InvalidArgument(
                "vec_normalize: pass either vec_normalize= or observation=, not both"
            )
        if vec_normalize is None and observation is None:
            get_env = getattr(model, "get_env", None)
            vec_normalize = specs.find_vec_normalize(get_env() if callable(get_env) else None)
        if vec_normalize is False:
            vec_normalize = None
        if observation is None or action is None:
            model_observation, model_action = specs.sb3_specs(model, vec_normalize)
            observation = model_observation if observation is None else observation
            action = model_action if action is None else action
        return self.put_skill(
            name,
            specs.sb3_policy_weights(model),
            observation,
            action,
            description=description,
            labels=labels,
            sizes=sizes,
            breaking_change=breaking_change,
            timeout=timeout,
        )

    def put_torch_skill(
        self,
        name: str,
        module: Any,
        observation: pb.ObservationSpec,
        action: pb.ActionSpec,
        *,
        description: str = "",
        labels: Mapping[str, str] | None = None,
        sizes: Sequence[int] = (),
        breaking_change: bool = False,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion:
        """Uploads a torch nn.Sequential of Linear layers and Tanh or ReLU (the other
        arguments are `put_skill`'s). Needs torch."""
        return self.put_skill(
            name,
            specs.torch_sequential_weights(module),
            observation,
            action,
            description=description,
            labels=labels,
            sizes=sizes,
            breaking_change=breaking_change,
            timeout=timeout,
        )

    @overload
    def get_skill(
        self,
        name: str,
        version: int = 0,
        include_weights: Literal[False] = False,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion: ...

    @overload
    def get_skill(
        self,
        name: str,
        version: int,
        include_weights: Literal[True],
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> tuple[pb.SkillVersion, bytes]: ...

    @overload
    def get_skill(
        self,
        name: str,
        version: int = 0,
        *,
        include_weights: Literal[True],
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> tuple[pb.SkillVersion, bytes]: ...

    @overload
    def get_skill(
        self,
        name: str,
        version: int = 0,
        include_weights: bool = False,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion | tuple[pb.SkillVersion, bytes]: ...

    def get_skill(
        self,
        name: str,
        version: int = 0,
        include_weights: bool = False,
        *,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.SkillVersion | tuple[pb.SkillVersion, bytes]:
        """The skill version (0: the latest non-deprecated); with `include_weights` a
        (SkillVersion, firl safetensors bytes) pair."""
        request = pb.GetSkillRequest(
            name=name, version=count(version, "version"), include_weights=include_weights
        )
        r = self._call("GetSkill", self.skills.GetSkill, request, timeout)
        return (r.skill, r.weights) if include_weights else r.skill

    def list_skills(
        self, labels: Mapping[str, str] | None = None, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> list[pb.SkillVersion]:
        """The latest version of every skill (all pages, `timeout` each), optionally only
        those with all of `labels`."""
        out: list[pb.SkillVersion] = []
        token = ""
        while True:
            request = pb.ListSkillsRequest(page_token=token, label_filter=dict(labels or {}))
            r = self._call("ListSkills", self.skills.ListSkills, request, timeout)
            out.extend(r.skills)
            token = r.next_page_token
            if not token:
                return out

    def skill_versions(
        self, name: str, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> list[pb.SkillVersion]:
        """Every version of skill `name`, oldest first."""
        r = self._call(
            "ListSkillVersions",
            self.skills.ListSkillVersions,
            pb.ListSkillVersionsRequest(name=name),
            timeout,
        )
        return list(r.versions)

    def deprecate_skill(
        self, name: str, version: int, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.SkillVersion:
        """Deprecates a version: `get_skill(name)` and new pools no longer follow it."""
        request = pb.DeprecateSkillVersionRequest(name=name, version=count(version, "version"))
        return self._call(
            "DeprecateSkillVersion", self.skills.DeprecateSkillVersion, request, timeout
        )

    # ------------------------------------------------------------------ tasks

    def create_task(
        self,
        name: str,
        pool: Iterable[SkillRefLike],
        *,
        observation: ObservationChoice = "minimal",
        fit: FitChoice = None,
        auto_refit: bool = False,
        description: str = "",
        rollout: RolloutChoice = None,
        learn_from_corrections: bool = False,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.Task:
        """Creates a task over `pool` (skill names following their latest version, (name,
        version) pairs or SkillRefs). `observation` is what the controller reads: "minimal",
        "full", feature names, or a maximum number of automatic features. `fit` a FitConfig
        or its fields as a dict (e.g. {"seed": 1, "max_epochs": 500, "loss": "plain"}; see
        `fit_config` for the names its enums take). `rollout` how new controllers go live
        (see `rollout_policy`; default immediate). With `learn_from_corrections`, fits also
        use the correction demonstrations ActStream sessions keep after a person takes over
        (README "Corrections")."""
        spec = pb.TaskSpec(
            name=name,
            description=description,
            pool=[_skill_ref(e, k) for k, e in enumerate(pool)],
            observation=_selection(observation),
            fit=fit_config(fit),
            auto_refit=auto_refit,
            rollout=rollout_policy(rollout),
            learn_from_corrections=bool(learn_from_corrections),
        )
        return self._call(
            "CreateTask", self.tasks.CreateTask, pb.CreateTaskRequest(spec=spec), timeout
        )

    def get_task(self, name: str, *, timeout: Timeout = DEFAULT_TIMEOUT) -> pb.Task:
        """The task: its spec, live and candidate controller versions, rollout decisions."""
        return self._call("GetTask", self.tasks.GetTask, pb.GetTaskRequest(name=name), timeout)

    def list_tasks(self, *, timeout: Timeout = DEFAULT_TIMEOUT) -> list[pb.Task]:
        """Every task (all pages, `timeout` each)."""
        out: list[pb.Task] = []
        token = ""
        while True:
            r = self._call(
                "ListTasks", self.tasks.ListTasks, pb.ListTasksRequest(page_token=token), timeout
            )
            out.extend(r.tasks)
            token = r.next_page_token
            if not token:
                return out

    def update_pool(
        self, task: str, pool: Iterable[SkillRefLike], *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.Task:
        """Replaces the task's pool (entries as `create_task` takes them)."""
        request = pb.UpdatePoolRequest(
            task=task, pool=[_skill_ref(e, k) for k, e in enumerate(pool)]
        )
        return self._call("UpdatePool", self.tasks.UpdatePool, request, timeout)

    def get_controller(
        self, task: str, version: int = 0, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.Controller:
        """A fitted controller of `task` (0: the live one), with its fit report."""
        request = pb.GetControllerRequest(task=task, version=count(version, "version"))
        return self._call("GetController", self.tasks.GetController, request, timeout)

    def promote(
        self, task: str, version: int = 0, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.Task:
        """Makes `version` (0: the candidate) live."""
        request = pb.PromoteControllerRequest(task=task, version=count(version, "version"))
        return self._call("PromoteController", self.tasks.PromoteController, request, timeout)

    def rollback(
        self, task: str, to_version: int = 0, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.Task:
        """Rejects the candidate; with none, makes `to_version` live again (the live one is
        rejected)."""
        request = pb.RollbackControllerRequest(
            task=task, to_version=count(to_version, "to_version")
        )
        return self._call("RollbackController", self.tasks.RollbackController, request, timeout)

    def set_rollout(
        self, task: str, rollout: RolloutChoice, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> pb.Task:
        """Replaces the task's rollout policy (see `rollout_policy`)."""
        request = pb.SetRolloutRequest(task=task, rollout=rollout_policy(rollout))
        return self._call("SetRollout", self.tasks.SetRollout, request, timeout)

    def set_fit(self, task: str, fit: FitChoice, *, timeout: Timeout = DEFAULT_TIMEOUT) -> pb.Task:
        """Replaces the task's fit settings (a dict as `fit_config` takes it, or a FitConfig;
        unset fields take the server's defaults). The live controller stays; the next fit uses
        them, and a task with auto_refit and demonstrations is refitted by the server."""
        config = fit_config(fit)
        request = pb.SetFitRequest(task=task, fit=config if config is not None else pb.FitConfig())
        return self._call("SetFit", self.tasks.SetFit, request, timeout)

    def task_stats(self, task: str, *, timeout: Timeout = DEFAULT_TIMEOUT) -> list[pb.VersionStats]:
        """Every controller version of `task`, oldest first: its role ("live", "candidate",
        "rejected", "retired") and how its episodes ended (`stats`)."""
        r = self._call(
            "GetTaskStats", self.tasks.GetTaskStats, pb.GetTaskStatsRequest(task=task), timeout
        )
        return list(r.versions)

    # ------------------------------------------------------------------ demonstrations

    def upload_demonstration(
        self,
        task: str,
        steps: Iterable[StepLike],
        *,
        feature_names: Sequence[str] = (),
        description: str = "",
        grid_size: int = 0,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> pb.Demonstration:
        """Uploads one demonstration of `task`: steps as firl.Step, dicts, or tuples
        (observation, action, reward[, minimal[, features]]), sent after a header in chunks.
        The server checks every step against the task's pool before storing anything. MiniGrid
        steps may carry just the 147 image values when the steps are one episode from its
        reset: the server computes their door memory and unseen-cell counts, in a grid of
        side `grid_size` (0: 9)."""
        messages = [Step.of(s, k).message(k) for k, s in enumerate(steps)]
        if not messages:
            raise InvalidArgument("steps: a demonstration needs at least one step")
        per_step = max(1, messages[0].ByteSize())
        chunk = max(1, DEMO_CHUNK_BYTES // per_step)
        header = pb.DemoHeader(
            task=task,
            feature_names=list(feature_names),
            description=description,
            grid_size=count(grid_size, "grid_size"),
        )

        def requests() -> Iterator[pb.UploadDemonstrationRequest]:
            yield pb.UploadDemonstrationRequest(header=header)
            for at in range(0, len(messages), chunk):
                yield pb.UploadDemonstrationRequest(steps=messages[at : at + chunk])

        return self._call(
            "UploadDemonstration", self.demos.UploadDemonstration, requests(), timeout
        )

    def list_demonstrations(
        self, task: str, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> list[pb.Demonstration]:
        """The demonstrations of `task` (uploaded and corrections), oldest first."""
        r = self._call(
            "ListDemonstrations",
            self.demos.ListDemonstrations,
            pb.ListDemonstrationsRequest(task=task),
            timeout,
        )
        return list(r.demonstrations)

    def delete_demonstration(
        self, task: str, demo_id: int, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> None:
        """Deletes demonstration `demo_id` of `task`."""
        request = pb.DeleteDemonstrationRequest(task=task, id=count(demo_id, "demo_id"))
        self._call("DeleteDemonstration", self.demos.DeleteDemonstration, request, timeout)

    # ------------------------------------------------------------------ fits

    def start_fit(
        self, task: str, *, force: bool = False, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> Job:
        """Queues a fit of `task`'s controller; returns the job at once. The fit's report
        (`job.report` once it ran, `Controller.report`) says how well the pool and the
        controller explain the demonstrations; a fit the task's quality gate refuses ends
        FAILED naming the worst stage and the nearest skill, and the live controller stays,
        unless `force` (then the report's `gate.forced` is set)."""
        job = self._call(
            "StartFit",
            self.fits.StartFit,
            pb.StartFitRequest(task=task, force=bool(force)),
            timeout,
        )
        return Job.from_message(job)

    def get_job(self, job_id: str, *, timeout: Timeout = DEFAULT_TIMEOUT) -> Job:
        """The job's current state."""
        return Job.from_message(
            self._call("GetJob", self.fits.GetJob, pb.GetJobRequest(id=job_id), timeout)
        )

    def list_jobs(self, task: str = "", *, timeout: Timeout = DEFAULT_TIMEOUT) -> list[Job]:
        """The fit jobs of `task` (empty: of every task)."""
        r = self._call("ListJobs", self.fits.ListJobs, pb.ListJobsRequest(task=task), timeout)
        return [Job.from_message(j) for j in r.jobs]

    def cancel_job(self, job_id: str, *, timeout: Timeout = DEFAULT_TIMEOUT) -> Job:
        """Cancels a job: a queued one at once, a running one at its next epoch (the reply
        waits up to 5 s for its final state); a finished one is returned unchanged."""
        return Job.from_message(
            self._call("CancelJob", self.fits.CancelJob, pb.CancelJobRequest(id=job_id), timeout)
        )

    def watch(
        self,
        job_id: str,
        *,
        progress: bool = True,
        raise_on_failure: bool = True,
        timeout: float | None = None,
    ) -> Job:
        """Follows a job (WatchJob) to its end, with a tqdm bar over epochs when `progress`;
        returns the final job (its `state` a `firl.JobState`), raising FitFailed if it did not
        succeed (unless told not to). `timeout` bounds the whole wait in seconds (None, the
        default: as long as the fit takes; the client's default timeout does not apply):
        past it DeadlineExceeded, and the job goes on (`cancel_job` stops it)."""
        limit = check_timeout(timeout)
        job = self.get_job(job_id)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            task = self.get_task(job.task)
            total = task.spec.fit.max_epochs if task.spec.HasField("fit") else 0
            bar = tqdm(total=total or 2000, desc=f"fit {job.task}", unit="epoch", leave=True)
        try:
            updates = self.fits.WatchJob(pb.GetJobRequest(id=job_id), timeout=limit)
            for update in stream("WatchJob", updates, limit):
                job = Job.from_message(update)
                if bar is not None:
                    bar.n = job.epoch
                    bar.set_postfix(loss=f"{job.loss:.3g}", state=str(job.state))
                    bar.refresh()
        except DeadlineExceeded as e:
            if limit is None:  # the server's own deadline, not this watch's
                raise
            raise DeadlineExceeded(
                f"fit job {job_id} of task {job.task!r} did not end within {limit:g} s (last "
                f"seen {job.state} at epoch {job.epoch}); it goes on: cancel_job({job_id!r}) "
                "stops it",
                "WatchJob",
                limit,
            ) from e
        finally:
            if bar is not None:
                if job.state == JobState.SUCCEEDED:
                    bar.total = job.epoch  # a fit may converge before max_epochs
                    bar.n = job.epoch
                    bar.refresh()
                bar.close()
        if not job.done:
            raise FirlError(
                grpc.StatusCode.UNAVAILABLE,
                f"the watch of job {job_id} ended in state {job.state}",
                "WatchJob",
            )
        if raise_on_failure and job.state != JobState.SUCCEEDED:
            raise FitFailed(job)
        return job

    def fit(
        self,
        task: str,
        *,
        progress: bool = True,
        raise_on_failure: bool = True,
        force: bool = False,
        timeout: float | None = None,
    ) -> Job:
        """Starts a fit of `task` and watches it to the end (see `watch`, whose `timeout` this
        is; StartFit itself takes the client's default); the final job carries the fit report
        (`job.report`) and prints its state by name (`job.state`, a `firl.JobState`)."""
        job = self.start_fit(task, force=force)
        return self.watch(
            job.id, progress=progress, raise_on_failure=raise_on_failure, timeout=timeout
        )

    # ------------------------------------------------------------------ acting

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
    ) -> Decision:
        """One decision for a raw observation (what the pool's skills read). Act keeps
        nothing between calls: for pools whose skills read the door memory or unseen cells, a
        client sending only the 147 image values passes the previous step's
        `Decision.session_state` (empty: this step starts an episode, in a grid of side
        `grid_size`, 0: 9) and, when it executed another action than the one returned then,
        `executed_action`. With `controller_version` 0, `episode_id` picks the episode's
        version during a canary rollout. `firl.UnarySession` chains them."""
        request = pb.ActRequest(
            task=task,
            controller_version=count(controller_version, "controller_version"),
            observation=observation_message(observation, minimal, features),
            session_state=bytes(session_state),
            grid_size=count(grid_size, "grid_size"),
            episode_id=episode_id,
        )
        if executed_action is not None:
            request.executed_action = count(executed_action, "executed_action")
        return Decision.from_message(self._call("Act", self.acting.Act, request, timeout))

    def act_skill(
        self,
        skill: str,
        observation: Values,
        *,
        version: int = 0,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> int | list[float]:
        """One skill as a policy, with no task: its action for one observation (the values
        the skill reads), an index for discrete skills or the continuous values. `version`
        0 is the skill's current version. See `act_skill_batch` for many at once."""
        return self.act_skill_batch(skill, [observation], version=version, timeout=timeout)[0]

    def act_skill_batch(
        self,
        skill: str,
        observations: Iterable[Values],
        *,
        version: int = 0,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> list[int | list[float]]:
        """`act_skill` for each observation, in one ActSkill call (at most the server's
        max_batch)."""
        request = pb.ActSkillRequest(
            skill=skill,
            version=count(version, "version"),
            observations=[observation_message(o, (), ()) for o in observations],
        )
        reply = self._call("ActSkill", self.acting.ActSkill, request, timeout)
        return [
            list(a.continuous_action) if len(a.continuous_action) else int(a.action)
            for a in reply.actions
        ]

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
    ) -> pb.ReportEpisodeResponse:
        """Counts how an episode ended for the controller version that acted in it (its
        decisions' `controller_version`). A retry with the same `episode_id` is not counted
        again (`recorded` False); `stats` are the version's outcomes after the report."""
        request = pb.ReportEpisodeRequest(
            task=task,
            controller_version=count(controller_version, "controller_version"),
            episode=pb.EpisodeEnd(
                episode_id=episode_id,
                success=bool(success),
                total_return=float(total_return),
                steps=count(steps, "steps"),
            ),
        )
        return self._call("ReportEpisode", self.acting.ReportEpisode, request, timeout)

    def act_batch(
        self,
        task: str,
        observations: Sequence[Values],
        minimal: Sequence[Values] = (),
        *,
        features: Sequence[Values] = (),
        controller_version: int = 0,
        timeout: Timeout = DEFAULT_TIMEOUT,
    ) -> list[Decision]:
        """Decisions for many observations at once; `minimal[k]` and `features[k]` go with
        `observations[k]`."""
        if len(minimal) and len(minimal) != len(observations):
            raise InvalidArgument(
                f"minimal: {len(minimal)} minimal observations for {len(observations)} observations"
            )
        if len(features) and len(features) != len(observations):
            raise InvalidArgument(
                f"features: {len(features)} feature lists for {len(observations)} observations"
            )
        messages = [
            observation_message(
                o, minimal[k] if len(minimal) else (), features[k] if len(features) else ()
            )
            for k, o in enumerate(observations)
        ]
        request = pb.ActBatchRequest(
            task=task,
            controller_version=count(controller_version, "controller_version"),
            observations=messages,
        )
        r = self._call("ActBatch", self.acting.ActBatch, request, timeout)
        return [Decision.from_message(a) for a in r.actions]

    def session(self, task: str, *, timeout: float | None = None) -> ActSession:
        """An ActStream session on `task`: one decision per step, episodes marked by
        `episode_start` (the server switches controller only there). Close it when done (or
        use it in a `with` block). `timeout` bounds the whole stream (None, the default: no
        deadline; the client's default timeout does not apply)."""
        self._check_open()
        return ActSession(self.acting, task, timeout=check_timeout(timeout))

    def unary_session(
        self, task: str, controller_version: int = 0, *, timeout: Timeout = DEFAULT_TIMEOUT
    ) -> UnarySession:
        """Episodes on `task` over unary Act calls chaining `session_state`, with the same
        `step()` as `session()`: for callers that cannot hold a stream open. `timeout` is
        each call's (default: the client's)."""
        return UnarySession(self, task, controller_version, timeout=timeout)
