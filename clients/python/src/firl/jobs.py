"""Fit jobs as the client hands them back: `Job`, with its state a `JobState`."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from datetime import datetime, timezone

from .v1_stubs import pb

__all__ = ["FINISHED", "Job", "JobState"]


class JobState(enum.IntEnum):
    """A fit job's state: the proto's firl.v1.JobState without its JOB_STATE_ prefix.

    An IntEnum, so a state compares equal to the proto's ints (`JobState.SUCCEEDED ==
    firl.pb.JOB_STATE_SUCCEEDED == 3`, code written against `job.state == 3` keeps working)
    and shows its name: `str()` and f-strings give "SUCCEEDED", `repr()`
    "<JobState.SUCCEEDED: 3>". A value this client does not know (a newer server's) becomes a
    member named UNKNOWN_<value> instead of failing.
    """

    UNSPECIFIED = 0
    QUEUED = 1
    RUNNING = 2
    SUCCEEDED = 3
    FAILED = 4
    CANCELLED = 5

    def __str__(self) -> str:
        return self.name

    def __format__(self, format_spec: str) -> str:
        return format(self.name, format_spec)

    @classmethod
    def _missing_(cls, value: object) -> JobState | None:
        if isinstance(value, int) and not isinstance(value, bool):
            member = int.__new__(cls, value)
            member._name_ = f"UNKNOWN_{value}"
            member._value_ = value
            return member
        return None


FINISHED = frozenset({JobState.SUCCEEDED, JobState.FAILED, JobState.CANCELLED})


@dataclass(frozen=True)
class Job:
    """A fit job (what StartFit, GetJob, ListJobs, CancelJob and WatchJob answer, and what
    `Client.fit` and `Client.watch` return).

    The fields are the proto's firl.v1.Job's, made plain: `state` a `JobState` (compares
    equal to the proto's ints, prints as its name), `report` the fit report once the fit ran
    (else None), `created` and `finished` timezone-aware UTC datetimes (None: not yet), and
    `message` the pb.Job itself for anything else (e.g. to serialise it).
    """

    id: str
    task: str
    state: JobState
    epoch: int = 0
    loss: float = 0.0
    # Set when the job succeeded.
    controller_version: int = 0
    error: str = ""
    # "user" or "auto-refit".
    trigger: str = ""
    created: datetime | None = field(default=None, repr=False)
    finished: datetime | None = field(default=None, repr=False)
    report: pb.FitReport | None = field(default=None, repr=False)
    force: bool = False
    message: pb.Job = field(default_factory=pb.Job, repr=False, compare=False)

    @classmethod
    def from_message(cls, job: pb.Job) -> Job:
        """The Job of the proto's message."""
        return cls(
            id=job.id,
            task=job.task,
            state=JobState(job.state),
            epoch=job.epoch,
            loss=job.loss,
            controller_version=job.controller_version,
            error=job.error,
            trigger=job.trigger,
            created=job.created.ToDatetime(timezone.utc) if job.HasField("created") else None,
            finished=job.finished.ToDatetime(timezone.utc) if job.HasField("finished") else None,
            report=job.report if job.HasField("report") else None,
            force=job.force,
            message=job,
        )

    @property
    def done(self) -> bool:
        """Whether the job has ended (SUCCEEDED, FAILED or CANCELLED)."""
        return self.state in FINISHED

    @property
    def succeeded(self) -> bool:
        """Whether the job ended SUCCEEDED (its controller is stored: `controller_version`)."""
        return self.state == JobState.SUCCEEDED
