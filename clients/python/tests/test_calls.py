"""Every RPC of the typed helpers goes through one wrapping (Client._call): a closed client
refuses before sending, a bad timeout is refused before sending, the call runs under its
own timeout or the client's default, and a grpc error comes back as a FirlError naming the
RPC and the deadline. Checked helper by helper against an address where nothing listens
(each call fails UNAVAILABLE at once, so every RPC is reached without a server's state)."""

from __future__ import annotations

import socket

import grpc
import numpy as np
import pytest

import firl
from firl import skills

OBS = [0.0, 0.0, 0.0, 0.0]
WEIGHTS = skills.numpy_weights({"0.weight": np.zeros((2, 4)), "0.bias": np.zeros(2)})

# (the RPC, a helper call reaching it)
CALLS = [
    ("Ping", lambda c, **t: c.ping(**t)),
    (
        "PutSkill",
        lambda c, **t: c.put_skill("s", WEIGHTS, skills.box([4]), skills.discrete(2), **t),
    ),
    ("GetSkill", lambda c, **t: c.get_skill("s", **t)),
    ("GetSkill", lambda c, **t: c.get_skill("s", 1, True, **t)),
    ("ListSkills", lambda c, **t: c.list_skills(**t)),
    ("ListSkillVersions", lambda c, **t: c.skill_versions("s", **t)),
    ("DeprecateSkillVersion", lambda c, **t: c.deprecate_skill("s", 1, **t)),
    ("CreateTask", lambda c, **t: c.create_task("t", ["s"], **t)),
    ("GetTask", lambda c, **t: c.get_task("t", **t)),
    ("ListTasks", lambda c, **t: c.list_tasks(**t)),
    ("UpdatePool", lambda c, **t: c.update_pool("t", ["s"], **t)),
    ("GetController", lambda c, **t: c.get_controller("t", **t)),
    ("PromoteController", lambda c, **t: c.promote("t", **t)),
    ("RollbackController", lambda c, **t: c.rollback("t", **t)),
    ("SetRollout", lambda c, **t: c.set_rollout("t", "canary", **t)),
    ("SetFit", lambda c, **t: c.set_fit("t", {"seed": 1}, **t)),
    ("GetTaskStats", lambda c, **t: c.task_stats("t", **t)),
    ("UploadDemonstration", lambda c, **t: c.upload_demonstration("t", [(OBS, 0, 1.0)], **t)),
    ("ListDemonstrations", lambda c, **t: c.list_demonstrations("t", **t)),
    ("DeleteDemonstration", lambda c, **t: c.delete_demonstration("t", 1, **t)),
    ("StartFit", lambda c, **t: c.start_fit("t", **t)),
    ("GetJob", lambda c, **t: c.get_job("1", **t)),
    ("ListJobs", lambda c, **t: c.list_jobs(**t)),
    ("CancelJob", lambda c, **t: c.cancel_job("1", **t)),
    ("Act", lambda c, **t: c.act("t", OBS, **t)),
    ("ActSkill", lambda c, **t: c.act_skill("s", OBS, **t)),
    ("ActSkill", lambda c, **t: c.act_skill_batch("s", [OBS], **t)),
    (
        "ReportEpisode",
        lambda c, **t: c.report_episode("t", 1, "e", success=True, total_return=1, steps=1, **t),
    ),  # noqa: E501
    ("ActBatch", lambda c, **t: c.act_batch("t", [OBS], **t)),
]
IDS = [f"{k}-{rpc}" for k, (rpc, _) in enumerate(CALLS)]


@pytest.fixture(scope="module")
def nowhere() -> str:
    """A loopback address nothing listens on (a port the OS gave and took back)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return f"127.0.0.1:{port}"


@pytest.fixture(scope="module")
def silent():
    """A loopback address that takes connections and never answers: calls last until their
    deadline."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(64)
        yield f"127.0.0.1:{s.getsockname()[1]}"


def test_every_typed_rpc_is_listed():
    """CALLS covers every unary and client-streaming RPC of the stubs the helpers use."""
    from firl.v1 import firl_pb2

    used = {"Skills", "Tasks", "Demonstrations", "Fits", "Acting"}
    rpcs = {
        m.name
        for s in firl_pb2.DESCRIPTOR.services_by_name.values()
        if s.name in used
        for m in s.methods
        if not m.server_streaming
        and not (m.client_streaming and m.name not in ("PutSkill", "UploadDemonstration"))
    }
    assert rpcs - {rpc for rpc, _ in CALLS} == set()


@pytest.mark.parametrize("rpc,call", CALLS, ids=IDS)
def test_each_rpc_is_translated_naming_itself(nowhere, rpc, call):
    with firl.Client(nowhere, timeout=7.5) as client:
        for timeout in ({}, {"timeout": 2.5}, {"timeout": None}):
            with pytest.raises(firl.FirlError) as e:
                call(client, **timeout)
            assert type(e.value) is firl.FirlError, e.value
            assert e.value.code == grpc.StatusCode.UNAVAILABLE and e.value.method == rpc
        with pytest.raises(firl.InvalidArgument, match="timeout"):
            call(client, timeout=-1)
    with pytest.raises(firl.FailedPrecondition, match="is closed"):
        call(client)


@pytest.mark.parametrize("rpc,call", CALLS, ids=IDS)
def test_each_rpc_runs_under_its_own_timeout_or_the_clients(silent, rpc, call):
    with firl.Client(silent, timeout=0.2) as client:
        for kwargs, timeout in (({}, 0.2), ({"timeout": 0.05}, 0.05)):
            with pytest.raises(firl.DeadlineExceeded) as e:
                call(client, **kwargs)
            assert (e.value.method, e.value.timeout) == (rpc, timeout)
            assert f"within the timeout of {timeout:g} s" in e.value.message
