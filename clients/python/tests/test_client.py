"""The Client against a real server: skills from numpy-made safetensors, tasks, a
demonstration, a fit watched to its end, acting, listing, and errors carrying the server's
status code and message (the box skills and task: conftest.py)."""

from __future__ import annotations

import hashlib

import grpc
import numpy as np
import pytest
import safetensors.numpy

import firl
from box_skills import OBS, action, observations
from firl import skills


def test_put_skill_stores_versions_with_their_digest(client, nets):
    weights = skills.numpy_weights(nets["mlp"], activation="tanh")
    first = client.put_skill("box-versions", weights, skills.box([OBS]), skills.discrete(2))
    # Another description: a server stores nothing for an upload identical to the current
    # version (proto SkillManifest.breaking_change's comment).
    second = client.put_skill(
        "box-versions", weights, skills.box([OBS]), skills.discrete(2), description="second"
    )
    assert (first.version, second.version) == (1, 2)
    assert list(first.network.sizes) == [OBS, 8, 2]  # read from the tensors
    assert [v.version for v in client.skill_versions("box-versions")] == [1, 2]
    assert client.deprecate_skill("box-versions", 2).deprecated
    assert client.get_skill("box-versions").version == 1  # latest non-deprecated
    skill, data = client.get_skill("box-versions", 1, include_weights=True)
    assert skill.weights_sha256 == hashlib.sha256(data).hexdigest()
    stored = safetensors.numpy.load(data)  # stored and returned as firl safetensors
    np.testing.assert_array_equal(stored["layers.0.weight"], nets["mlp"]["0.weight"])
    np.testing.assert_array_equal(stored["layers.1.bias"], nets["mlp"]["2.bias"])


def test_lists_the_builtin_pool_and_filters_by_label(client, box_task):
    builtin = {s.name for s in client.list_skills(labels={"source": "builtin"})}
    assert builtin == {f"open-{c}" for c in ("red", "green", "blue", "purple", "yellow", "grey")}
    assert {s.name for s in client.list_skills(labels={"suite": "python"})} == {
        "box-left",
        "box-mlp",
    }
    # `firl serve` seeds the unseen-cell pool by default.
    open_red = client.get_skill("open-red")
    assert open_red.observation.kind == "minigrid-egocentric+door-memory+unseen-cells"
    assert open_red.labels["pool"] == "unseen-cells"
    assert "box-task" in {t.spec.name for t in client.list_tasks()}


def test_demo_fit_and_act_follow_the_demonstrated_phases(client, nets, box_task):
    assert box_task["demo"].steps == 16 and box_task["demo"].total_reward == 2.0
    assert [d.id for d in client.list_demonstrations("box-task")] == [box_task["demo"].id]
    job = box_task["job"]
    assert job.state == firl.pb.JOB_STATE_SUCCEEDED and job.controller_version == 1
    controller = client.get_controller("box-task")
    assert [s.name for s in controller.skills] == ["box-left", "box-mlp"]
    assert controller.matched_fraction == 1.0
    assert client.get_job(job.id).state == firl.pb.JOB_STATE_SUCCEEDED
    assert job.id in {j.id for j in client.list_jobs("box-task")}

    current = client.get_task("box-task").controller_version
    rng = np.random.default_rng(5)
    probes = observations(rng, nets["mlp"], 0, 5) + observations(rng, nets["mlp"], 1, 5)
    for x in probes:
        d = client.act("box-task", x, [1.0])
        assert (d.skill, d.action) == ("box-mlp", action(nets["mlp"], x))
        assert d.controller_version == current and len(d.weights) == 2
        d = client.act("box-task", x, [0.0])
        assert (d.skill, d.action) == ("box-left", 0)
    batch = client.act_batch("box-task", probes, [[1.0]] * len(probes))
    assert [d.action for d in batch] == [action(nets["mlp"], x) for x in probes]


def test_watch_shows_a_progress_bar_and_returns_the_final_job(client, box_task, capsys):
    job = client.fit("box-task", progress=True)
    assert job.state == firl.pb.JOB_STATE_SUCCEEDED and job.controller_version == 2
    bar = capsys.readouterr().err
    assert "fit box-task" in bar and "epoch" in bar


def test_errors_carry_the_status_code_and_the_servers_message(client):
    with pytest.raises(firl.FirlError) as e:
        client.create_task("bad name!", ["open-red"])
    assert e.value.code == grpc.StatusCode.INVALID_ARGUMENT
    assert e.value.code_name == "INVALID_ARGUMENT" and e.value.method == "CreateTask"
    assert e.value.message.startswith("spec.name: ")
    assert str(e.value).startswith("INVALID_ARGUMENT (CreateTask): spec.name")

    with pytest.raises(firl.FirlError) as e:
        client.create_task("error-task", ["open-red", "no-such-skill"])
    assert e.value.code_name == "NOT_FOUND" and "pool[1]" in e.value.message

    client.create_task("error-task", ["open-red", "open-blue"])
    with pytest.raises(firl.FirlError) as e:
        client.create_task("error-task", ["open-red"])
    assert e.value.code_name == "ALREADY_EXISTS"
    with pytest.raises(firl.FirlError) as e:
        client.start_fit("error-task")
    assert e.value.code_name == "FAILED_PRECONDITION" and "no demonstrations" in e.value.message
    with pytest.raises(firl.FirlError) as e:
        client.act("error-task", [1] * 147, [0.0, 0.0])
    assert e.value.code_name == "FAILED_PRECONDITION"
    with pytest.raises(firl.FirlError) as e:
        client.upload_demonstration("error-task", [([1] * 147, 9, 0.0, [0.0, 0.0])])
    assert e.value.code_name == "INVALID_ARGUMENT" and e.value.message.startswith("steps[0].action")
    assert client.list_demonstrations("error-task") == []  # nothing stored
    with pytest.raises(firl.FirlError) as e:
        client.get_task("no-such-task")
    assert e.value.code_name == "NOT_FOUND"


def test_bad_values_are_refused_before_sending(client):
    with pytest.raises(ValueError, match=r"steps\[1\]\.observation\[2\]: nan"):
        client.upload_demonstration(
            "box-task", [([0, 0, 0, 0], 0, 0.0), ([0, 0, float("nan"), 0], 0, 0.0)]
        )
    with pytest.raises(ValueError, match="observation: expected 'minimal'"):
        client.create_task("x", ["open-red"], observation="everything")
    with pytest.raises(ValueError, match="server: 'ftp://h:1'"):
        firl.Client("ftp://h:1")
    with pytest.raises(ValueError, match="ca/cert/key need an https://"):
        firl.Client("http://127.0.0.1:1", ca="ca.pem")


def test_act_stream_session_answers_each_step_and_reports_errors(client, nets):
    rng = np.random.default_rng(9)
    probes = observations(rng, nets["mlp"], 0, 3) + observations(rng, nets["mlp"], 1, 3)
    with client.session("box-task") as session:
        for k, x in enumerate(probes):
            d = session.step(x, [1.0], episode_start=k == 0)
            assert (d.skill, d.action) == ("box-mlp", action(nets["mlp"], x))
    with client.session("box-task") as session:
        with pytest.raises(firl.FirlError) as e:
            session.step([0.0] * 5, [1.0], episode_start=True)
        assert e.value.code_name == "INVALID_ARGUMENT" and e.value.method == "ActStream"
        assert "observation" in e.value.message


def test_a_cancelled_fit_raises_fit_failed(client, box_task):
    # A learning rate this small never converges: the fit runs until it is cancelled.
    client.create_task(
        "box-slow", ["box-left", "box-mlp"], fit={"learning_rate": 1e-9, "max_epochs": 100_000}
    )
    steps = [([0.1, 0.2, 0.3, 0.4], 0, 1.0, [0.0])]
    client.upload_demonstration("box-slow", steps)
    job = client.start_fit("box-slow")
    cancelled = client.cancel_job(job.id)
    assert cancelled.state == firl.pb.JOB_STATE_CANCELLED
    with pytest.raises(firl.FitFailed) as e:
        client.watch(job.id, progress=False)
    assert e.value.job.state == firl.pb.JOB_STATE_CANCELLED
    assert "ended JOB_STATE_CANCELLED" in str(e.value)
    assert client.watch(job.id, progress=False, raise_on_failure=False).id == job.id
    assert client.get_task("box-slow").controller_version == 0


def box_demo_steps(nets):
    """The box task's demonstration (conftest.box_task): action 0 with flag 0, box-mlp's
    action 1 with flag 1, each phase ending with a rewarded step."""
    rng = np.random.default_rng(11)
    obs = observations(rng, nets["mlp"], 1, 16)
    steps = [(o, 0, float(k == 7), [0.0]) for k, o in enumerate(obs[:8])]
    return steps + [(o, 1, float(k == 7), [1.0]) for k, o in enumerate(obs[8:])]


def test_a_fit_reports_its_quality_and_the_gate_refuses_a_pool_with_a_gap(client, nets, box_task):
    report = client.get_controller("box-task", 1).report
    assert report.gate.passed and not report.gate.forced and report.indicator == "discrete"
    assert (report.overall.steps, report.overall.covered) == (16, 16)
    assert report.overall.decisive_agreement == 1.0
    assert [(s.best_skill, s.first_step, s.last_step) for s in report.stages] == [
        ("box-left", 0, 7),
        ("box-mlp", 8, 15),
    ]
    assert box_task["job"].report == report

    # Without box-mlp no skill does the second phase: the fit is refused, naming it, and
    # nothing goes live; forced, it does, and the report says so.
    client.create_task("box-gap", ["box-left"], observation="minimal")
    client.upload_demonstration("box-gap", box_demo_steps(nets))
    with pytest.raises(firl.FitFailed) as failed:
        client.fit("box-gap", progress=False)
    assert "quality gate" in failed.value.job.error and "box-left" in failed.value.job.error
    assert failed.value.report is not None and not failed.value.report.gate.passed
    assert client.get_task("box-gap").controller_version == 0
    forced = client.fit("box-gap", progress=False, force=True)
    assert forced.force and forced.report.gate.forced and not forced.report.gate.passed
    assert client.get_controller("box-gap").report.gate.forced
