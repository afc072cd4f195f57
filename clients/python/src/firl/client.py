"""Client: typed helpers over the firl.v1 services (skills, tasks, demonstrations, fits,
acting), on one channel with an optional bearer token and TLS."""

from __future__ import annotations

import hashlib
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

import grpc

from . import skills as specs
from .acting import ActSession, UnarySession
from .channel import open_channel
from .errors import FirlError, FitFailed, rpc, stream
from .records import Decision, Step, count, observation_message
from .v1_stubs import pb
from .v1_stubs import rpc as stubs

DEFAULT_SERVER = "127.0.0.1:50051"
# Bytes of weights per PutSkill message and of steps per demonstration chunk: well under the
# server's default 4 MiB message limit.
WEIGHTS_CHUNK_BYTES = 1 << 20
DEMO_CHUNK_BYTES = 1 << 20
FINISHED = (pb.JOB_STATE_SUCCEEDED, pb.JOB_STATE_FAILED, pb.JOB_STATE_CANCELLED)


def _skill_ref(entry) -> pb.SkillRef:
    """A pool entry from a name (following the latest version), a (name, version) pair or a
    SkillRef."""
    if isinstance(entry, pb.SkillRef):
        return entry
    if isinstance(entry, str):
        return pb.SkillRef(name=entry, version=0)
    name, version = entry
    return pb.SkillRef(name=name, version=int(version))


def _selection(observation) -> pb.ObservationSelection:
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
    if isinstance(observation, (list, tuple)):
        return pb.ObservationSelection(features=pb.FeatureNames(names=list(observation)))
    raise ValueError(
        f"observation: expected 'minimal', 'full', a list of feature names or a maximum "
        f"number of automatic features, got {observation!r}"
    )


def _fit_config(fit) -> pb.FitConfig | None:
    if fit is None or isinstance(fit, pb.FitConfig):
        return fit
    return pb.FitConfig(**fit)


_ROLLOUT_MODES = {
    "immediate": pb.ROLLOUT_MODE_IMMEDIATE,
    "canary": pb.ROLLOUT_MODE_CANARY,
    "shadow": pb.ROLLOUT_MODE_SHADOW,
}


def rollout_policy(rollout) -> pb.RolloutPolicy | None:
    """A RolloutPolicy from "immediate" / "canary" / "shadow", a dict of its fields (mode
    by name, e.g. {"mode": "canary", "canary_share": 0.2, "min_episodes": 50}) or the
    message itself; unset fields take the server's defaults."""
    if rollout is None or isinstance(rollout, pb.RolloutPolicy):
        return rollout
    if isinstance(rollout, str):
        rollout = {"mode": rollout}
    fields = dict(rollout)
    mode = fields.pop("mode", "immediate")
    if mode not in _ROLLOUT_MODES:
        raise ValueError(f"rollout.mode: expected one of {sorted(_ROLLOUT_MODES)}, got {mode!r}")
    return pb.RolloutPolicy(mode=_ROLLOUT_MODES[mode], **fields)


class Client:
    """A connection to a firl server.

    `server` is "host:port" (plaintext, unless `tls`), "http://host:port" or
    "https://host:port". `token` is sent as `authorization: Bearer <token>` on every call
    (default: the FIRL_TOKEN environment variable, as firl's own clients read it). For TLS,
    `ca` is the PEM file of the CA that signed the server's certificate (default: the system's
    roots) and `cert`/`key` a client certificate for servers that require one.
    """

    def __init__(
        self,
        server: str = DEFAULT_SERVER,
        *,
        token: str | None = None,
        tls: bool = False,
        ca: str | Path | None = None,
        cert: str | Path | None = None,
        key: str | Path | None = None,
        options: Sequence[tuple[str, object]] = (),
    ):
        if token is None:
            token = os.environ.get("FIRL_TOKEN") or None
        self.server = server
        self._channel = open_channel(
            server, token=token, tls=tls, ca=ca, cert=cert, key=key, options=options
        )
        self.skills = stubs.SkillsStub(self._channel)
        self.tasks = stubs.TasksStub(self._channel)
        self.demos = stubs.DemonstrationsStub(self._channel)
        self.fits = stubs.FitsStub(self._channel)
        self.acting = stubs.ActingStub(self._channel)

    # ------------------------------------------------------------------ connection

    def close(self) -> None:
        self._channel.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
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

    @rpc("Ping")
    def ping(self) -> None:
        self.acting.Ping(pb.PingRequest())

    # ------------------------------------------------------------------ skills

    @rpc("PutSkill")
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
    ) -> pb.SkillVersion:
        """Uploads a new version of skill `name` (manifest, then the weights in chunks; the
        server checks them against their SHA-256). Returns the stored version."""
        network = pb.NetworkConfig()
        network.CopyFrom(weights.network)
        if sizes:
            network.sizes[:] = [int(s) for s in sizes]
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

        def messages():
            yield pb.PutSkillRequest(manifest=manifest)
            for at in range(0, len(weights.data), WEIGHTS_CHUNK_BYTES):
                yield pb.PutSkillRequest(weights_chunk=weights.data[at : at + WEIGHTS_CHUNK_BYTES])

        return self.skills.PutSkill(messages())

    def put_sb3_skill(
        self,
        name: str,
        model,
        *,
        observation: pb.ObservationSpec | None = None,
        action: pb.ActionSpec | None = None,
        **manifest,
    ) -> pb.SkillVersion:
        """Uploads a Stable-Baselines3 model's policy as it is (PPO, A2C, SAC, TD3, DQN with
        an MlpPolicy). Observation and action specs default to the model's spaces (a raw
        `box`); pass `observation=firl.skills.minigrid(scale=[1])` e.g. for a policy trained
        on MiniGrid's raw image. Needs torch and stable-baselines3."""
        if observation is None or action is None:
            model_observation, model_action = specs.sb3_specs(model)
            observation = model_observation if observation is None else observation
            action = model_action if action is None else action
        return self.put_skill(
            name, specs.sb3_policy_weights(model), observation, action, **manifest
        )

    def put_torch_skill(
        self,
        name: str,
        module,
        observation: pb.ObservationSpec,
        action: pb.ActionSpec,
        **manifest,
    ) -> pb.SkillVersion:
        """Uploads a torch nn.Sequential of Linear layers and Tanh or ReLU. Needs torch."""
        return self.put_skill(
            name, specs.torch_sequential_weights(module), observation, action, **manifest
        )

    @rpc("GetSkill")
    def get_skill(self, name: str, version: int = 0, include_weights: bool = False):
        """The skill version (0: the latest non-deprecated); with `include_weights` a
        (SkillVersion, firl safetensors bytes) pair."""
        r = self.skills.GetSkill(
            pb.GetSkillRequest(name=name, version=version, include_weights=include_weights)
        )
        return (r.skill, r.weights) if include_weights else r.skill

    @rpc("ListSkills")
    def list_skills(self, labels: Mapping[str, str] | None = None) -> list[pb.SkillVersion]:
        """The latest version of every skill (all pages), optionally only those with all of
        `labels`."""
        out, token = [], ""
        while True:
            r = self.skills.ListSkills(
                pb.ListSkillsRequest(page_token=token, label_filter=dict(labels or {}))
            )
            out.extend(r.skills)
            token = r.next_page_token
            if not token:
                return out

    @rpc("ListSkillVersions")
    def skill_versions(self, name: str) -> list[pb.SkillVersion]:
        return list(self.skills.ListSkillVersions(pb.ListSkillVersionsRequest(name=name)).versions)

    @rpc("DeprecateSkillVersion")
    def deprecate_skill(self, name: str, version: int) -> pb.SkillVersion:
        return self.skills.DeprecateSkillVersion(
            pb.DeprecateSkillVersionRequest(name=name, version=version)
        )

    # ------------------------------------------------------------------ tasks

    @rpc("CreateTask")
    def create_task(
        self,
        name: str,
        pool: Iterable,
        *,
        observation="minimal",
        fit: pb.FitConfig | Mapping | None = None,
        auto_refit: bool = False,
        description: str = "",
        rollout=None,
        learn_from_corrections: bool = False,
    ) -> pb.Task:
        """Creates a task over `pool` (skill names following their latest version, (name,
        version) pairs or SkillRefs). `observation` is what the controller reads: "minimal",
        "full", feature names, or a maximum number of automatic features. `fit` a FitConfig
        or its fields as a dict (e.g. {"seed": 1, "max_epochs": 500}). `rollout` how new
        controllers go live (see `rollout_policy`; default immediate). With
        `learn_from_corrections`, fits also use the correction demonstrations ActStream
        sessions keep after a person takes over (README "Corrections")."""
        spec = pb.TaskSpec(
            name=name,
            description=description,
            pool=[_skill_ref(e) for e in pool],
            observation=_selection(observation),
            fit=_fit_config(fit),
            auto_refit=auto_refit,
            rollout=rollout_policy(rollout),
            learn_from_corrections=bool(learn_from_corrections),
        )
        return self.tasks.CreateTask(pb.CreateTaskRequest(spec=spec))

    @rpc("GetTask")
    def get_task(self, name: str) -> pb.Task:
        return self.tasks.GetTask(pb.GetTaskRequest(name=name))

    @rpc("ListTasks")
    def list_tasks(self) -> list[pb.Task]:
        out, token = [], ""
        while True:
            r = self.tasks.ListTasks(pb.ListTasksRequest(page_token=token))
            out.extend(r.tasks)
            token = r.next_page_token
            if not token:
                return out

    @rpc("UpdatePool")
    def update_pool(self, task: str, pool: Iterable) -> pb.Task:
        return self.tasks.UpdatePool(
            pb.UpdatePoolRequest(task=task, pool=[_skill_ref(e) for e in pool])
        )

    @rpc("GetController")
    def get_controller(self, task: str, version: int = 0) -> pb.Controller:
        return self.tasks.GetController(pb.GetControllerRequest(task=task, version=version))

    @rpc("PromoteController")
    def promote(self, task: str, version: int = 0) -> pb.Task:
        """Makes `version` (0: the candidate) live."""
        return self.tasks.PromoteController(
            pb.PromoteControllerRequest(task=task, version=count(version, "version"))
        )

    @rpc("RollbackController")
    def rollback(self, task: str, to_version: int = 0) -> pb.Task:
        """Rejects the candidate; with none, makes `to_version` live again (the live one is
        rejected)."""
        return self.tasks.RollbackController(
            pb.RollbackControllerRequest(task=task, to_version=count(to_version, "to_version"))
        )

    @rpc("SetRollout")
    def set_rollout(self, task: str, rollout) -> pb.Task:
        """Replaces the task's rollout policy (see `rollout_policy`)."""
        return self.tasks.SetRollout(
            pb.SetRolloutRequest(task=task, rollout=rollout_policy(rollout))
        )

    @rpc("GetTaskStats")
    def task_stats(self, task: str) -> list[pb.VersionStats]:
        """Every controller version of `task`, oldest first: its role ("live", "candidate",
        "rejected", "retired") and how its episodes ended (`stats`)."""
        return list(self.tasks.GetTaskStats(pb.GetTaskStatsRequest(task=task)).versions)

    # ------------------------------------------------------------------ demonstrations

    @rpc("UploadDemonstration")
    def upload_demonstration(
        self,
        task: str,
        steps: Iterable,
        *,
        feature_names: Sequence[str] = (),
        description: str = "",
        grid_size: int = 0,
    ) -> pb.Demonstration:
        """Uploads one demonstration of `task`: steps as firl.Step, dicts, or tuples
        (observation, action, reward[, minimal[, features]]), sent after a header in chunks.
        The server checks every step against the task's pool before storing anything. MiniGrid
        steps may carry just the 147 image values when the steps are one episode from its
        reset: the server computes their door memory and unseen-cell counts, in a grid of
        side `grid_size` (0: 9)."""
        messages = [Step.of(s, k).message(k) for k, s in enumerate(steps)]
        if not messages:
            raise ValueError("steps: a demonstration needs at least one step")
        per_step = max(1, messages[0].ByteSize())
        chunk = max(1, DEMO_CHUNK_BYTES // per_step)
        header = pb.DemoHeader(
            task=task,
            feature_names=list(feature_names),
            description=description,
            grid_size=count(grid_size, "grid_size"),
        )

        def requests():
            yield pb.UploadDemonstrationRequest(header=header)
            for at in range(0, len(messages), chunk):
                yield pb.UploadDemonstrationRequest(steps=messages[at : at + chunk])

        return self.demos.UploadDemonstration(requests())

    @rpc("ListDemonstrations")
    def list_demonstrations(self, task: str) -> list[pb.Demonstration]:
        return list(
            self.demos.ListDemonstrations(pb.ListDemonstrationsRequest(task=task)).demonstrations
        )

    @rpc("DeleteDemonstration")
    def delete_demonstration(self, task: str, demo_id: int) -> None:
        self.demos.DeleteDemonstration(pb.DeleteDemonstrationRequest(task=task, id=demo_id))

    # ------------------------------------------------------------------ fits

    @rpc("StartFit")
    def start_fit(self, task: str, *, force: bool = False) -> pb.Job:
        """Queues a fit of `task`'s controller; returns the job at once. The fit's report
        (`job.report` once it ran, `Controller.report`) says how well the pool and the
        controller explain the demonstrations; a fit the task's quality gate refuses ends
        FAILED naming the worst stage and the nearest skill, and the live controller stays,
        unless `force` (then the report's `gate.forced` is set)."""
        return self.fits.StartFit(pb.StartFitRequest(task=task, force=bool(force)))

    @rpc("GetJob")
    def get_job(self, job_id: str) -> pb.Job:
        return self.fits.GetJob(pb.GetJobRequest(id=job_id))

    @rpc("ListJobs")
    def list_jobs(self, task: str = "") -> list[pb.Job]:
        return list(self.fits.ListJobs(pb.ListJobsRequest(task=task)).jobs)

    @rpc("CancelJob")
    def cancel_job(self, job_id: str) -> pb.Job:
        return self.fits.CancelJob(pb.CancelJobRequest(id=job_id))

    def watch(self, job_id: str, *, progress: bool = True, raise_on_failure: bool = True) -> pb.Job:
        """Follows a job (WatchJob) to its end, with a tqdm bar over epochs when `progress`;
        returns the final job, raising FitFailed if it did not succeed (unless told not to)."""
        job = self.get_job(job_id)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            task = self.get_task(job.task)
            total = task.spec.fit.max_epochs if task.spec.HasField("fit") else 0
            bar = tqdm(total=total or 2000, desc=f"fit {job.task}", unit="epoch", leave=True)
        try:
            updates = self.fits.WatchJob(pb.GetJobRequest(id=job_id))
            for job in stream("WatchJob", updates):
                if bar is not None:
                    bar.n = job.epoch
                    bar.set_postfix(loss=f"{job.loss:.3g}", state=pb.JobState.Name(job.state)[10:])
                    bar.refresh()
        finally:
            if bar is not None:
                if job.state == pb.JOB_STATE_SUCCEEDED:
                    bar.total = job.epoch  # a fit may converge before max_epochs
                    bar.n = job.epoch
                    bar.refresh()
                bar.close()
        if job.state not in FINISHED:
            raise FirlError(
                grpc.StatusCode.UNAVAILABLE,
                f"the watch of job {job_id} ended in state {pb.JobState.Name(job.state)}",
                "WatchJob",
            )
        if raise_on_failure and job.state != pb.JOB_STATE_SUCCEEDED:
            raise FitFailed(job)
        return job

    def fit(
        self,
        task: str,
        *,
        progress: bool = True,
        raise_on_failure: bool = True,
        force: bool = False,
    ) -> pb.Job:
        """Starts a fit of `task` and watches it to the end (see `watch`); the final job
        carries the fit report (`job.report`)."""
        job = self.start_fit(task, force=force)
        return self.watch(job.id, progress=progress, raise_on_failure=raise_on_failure)

    # ------------------------------------------------------------------ acting

    @rpc("Act")
    def act(
        self,
        task: str,
        observation,
        minimal=(),
        features=(),
        *,
        controller_version: int = 0,
        session_state: bytes = b"",
        grid_size: int = 0,
        executed_action: int | None = None,
        episode_id: str = "",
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
        return Decision.from_message(self.acting.Act(request))

    @rpc("ReportEpisode")
    def report_episode(
        self,
        task: str,
        controller_version: int,
        episode_id: str,
        *,
        success: bool,
        total_return: float,
        steps: int,
    ) -> pb.ReportEpisodeResponse:
        """Counts how an episode ended for the controller version that acted in it (its
        decisions' `controller_version`). A retry with the same `episode_id` is not counted
        again (`recorded` False); `stats` are the version's outcomes after the report."""
        return self.acting.ReportEpisode(
            pb.ReportEpisodeRequest(
                task=task,
                controller_version=count(controller_version, "controller_version"),
                episode=pb.EpisodeEnd(
                    episode_id=episode_id,
                    success=bool(success),
                    total_return=float(total_return),
                    steps=count(steps, "steps"),
                ),
            )
        )

    @rpc("ActBatch")
    def act_batch(
        self,
        task: str,
        observations: Sequence,
        minimal: Sequence = (),
        *,
        controller_version: int = 0,
    ) -> list[Decision]:
        """Decisions for many observations at once; `minimal[k]` goes with `observations[k]`."""
        if minimal and len(minimal) != len(observations):
            raise ValueError(
                f"minimal: {len(minimal)} minimal observations for {len(observations)} observations"
            )
        messages = [
            observation_message(o, minimal[k] if minimal else ())
            for k, o in enumerate(observations)
        ]
        r = self.acting.ActBatch(
            pb.ActBatchRequest(
                task=task, controller_version=controller_version, observations=messages
            )
        )
        return [Decision.from_message(a) for a in r.actions]

    def session(self, task: str) -> ActSession:
        """An ActStream session on `task`: one decision per step, episodes marked by
        `episode_start` (the server switches controller only there). Close it when done."""
        return ActSession(self.acting, task)

    def unary_session(self, task: str, controller_version: int = 0) -> UnarySession:
        """Episodes on `task` over unary Act calls chaining `session_state`, with the same
        `step()` as `session()`: for callers that cannot hold a stream open."""
        return UnarySession(self, task, controller_version)
