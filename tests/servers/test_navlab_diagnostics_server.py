"""navlab's diagnostics over MCP in-process: diagnose -> result -> image tools, and the shared toolkit
(propose -> promote by the operator only -> list -> run on another card)."""

from __future__ import annotations

import base64

import pytest

from navlab.lab.jobs import JobQueue
from navlab.lab.jobs.worker import Worker
from tests.navlab.diag_support import registry  # noqa: F401  (a fixture)
from tests.navlab.diag_support import finished_train_job, run_in_process
from tests.servers.test_navlab_server import Roles, make_card

pytestmark = pytest.mark.anyio
CARD = "pil-control-b1"
PROBE = '''from navlab.lab.components import register


@register("diagnostic", "mean-speed", params={"episodes": "episodes per density"})
def mean_speed(subject, episodes=1):
    """Mean commanded forward speed over the driven steps."""
    rec = subject.record(densities=[0.16], episodes=episodes, max_steps=100)
    return {"mean_vx": float(rec.cmd[..., 0][rec.alive].mean()), "steps": int(rec.alive.sum())}
'''


async def setup_card(lab, R, card=CARD, plugin=True):
    await R.ok("experiment-starter", "nav_workspace_create", card_id=card, parent="anchor:pil-control@small")
    if plugin:
        await R.ok("experiment-builder", "nav_file_write", card_id=card, path="plugins/probe.py", text=PROBE)
    return finished_train_job(lab, card, seed=0, workspace=lab / "workspaces" / card)


def png_of(result) -> bytes:
    assert not result.is_error, result.content[0].text
    text, image = result.content  # the figure in words, for a reader who gets no image, then the PNG
    assert text.type == "text" and text.text
    assert image.type == "image" and image.mime_type == "image/png"
    return base64.b64decode(image.data)


@pytest.mark.slow
async def test_diagnose_result_and_images(lab, registry):
    make_card(lab)
    R = Roles(lab, "auto")
    train = await setup_card(lab, R)
    listing = await R.refused("mechanism-analyzer", "nav_diagnose", "unknown diagnostic 'sharpness'", card_id=CARD,
                              seed=0, diagnostic="sharpness")
    assert "built-in: action-distribution, failure-modes, lidar-sensitivity, rollout" in listing
    assert "workspace: mean-speed" in listing and "toolkit: none" in listing
    await R.refused("mechanism-analyzer", "nav_diagnose", "takes no parameter ['episode']", card_id=CARD, seed=0,
                    diagnostic="rollout", params={"episode": 1})
    await R.refused("mechanism-analyzer", "nav_diagnose", "no succeeded, queued or running train job for seed 2",
                    card_id=CARD, seed=2, diagnostic="rollout")
    job = await R.ok("mechanism-analyzer", "nav_diagnose", card_id=CARD, seed=0, diagnostic="rollout",
                     params={"density": 0.16, "indices": [0], "max_steps": 100})
    assert job["kind"] == "diagnose" and job["spec"]["train_job"] == train and job["depends_on"] == [train]
    pending = await R.ok("experiment-initial-analyzer", "nav_diagnostic_result", job_id=job["id"])
    assert pending["state"] == "queued" and pending["result"] is None
    await R.refused("mechanism-analyzer", "nav_plot_episode", "is queued", job_id=job["id"])
    assert run_in_process(lab, job["id"]) == 0
    done = await R.ok("mechanism-analyzer", "nav_diagnostic_result", job_id=job["id"])
    assert done["state"] == "succeeded", done["error"]
    assert [e["index"] for e in done["result"]["result"]["episodes"]] == [0]
    assert {a["kind"] for a in done["artefacts"]} == {"diagnostic", "plot", "rollout"}

    png = png_of(await R.call("mechanism-analyzer", "nav_plot_episode", job_id=job["id"], episode=0, step=10))
    assert png[:4] == b"\x89PNG" and (lab / "runs" / job["id"] / "plots" / "episode-0-step-10.png").exists()
    png_of(await R.call("experiment-initial-analyzer", "nav_diagnostic_image", job_id=job["id"], name="episode-0.png"))
    await R.refused("mechanism-analyzer", "nav_plot_episode", "recorded 1 episodes", job_id=job["id"], episode=3)
    await R.refused("mechanism-analyzer", "nav_plot_actions", "has no action histograms", job_id=job["id"])
    await R.refused("mechanism-analyzer", "nav_diagnostic_image", "its PNGs: episode-0.png", job_id=job["id"],
                    name="failure-modes.png")
    await R.refused("mechanism-analyzer", "nav_diagnostic_result", "is a train job", job_id=train)

    actions = await R.ok("mechanism-analyzer", "nav_diagnose", card_id=CARD, seed=0,
                         diagnostic="action-distribution", params={"episodes": 1, "densities": [0.16],
                                                                  "max_steps": 100})
    assert run_in_process(lab, actions["id"]) == 0
    png = png_of(await R.call("mechanism-analyzer", "nav_plot_actions", job_id=actions["id"]))
    assert png[:4] == b"\x89PNG" and (lab / "runs" / actions["id"] / "plots" / "actions.png").exists()
    await R.refused("code-reviewer", "nav_diagnose", "not in the manifest of role 'code-reviewer'", card_id=CARD,
                    seed=0, diagnostic="rollout")


@pytest.mark.slow
async def test_a_diagnose_job_runs_in_a_worker_process(lab):
    make_card(lab)
    R = Roles(lab, "auto")
    await setup_card(lab, R)
    job = await R.ok("mechanism-analyzer", "nav_diagnose", card_id=CARD, seed=0, diagnostic="mean-speed")
    assert Worker(lab, poll_s=0.05).run(max_jobs=1) == 1  # its own process: the server never imports plugins
    done = await R.ok("mechanism-analyzer", "nav_diagnostic_result", job_id=job["id"])
    assert done["state"] == "succeeded", done["error"]
    assert done["result"]["source"] == f"plugin {CARD}/probe.py" and done["result"]["result"]["steps"] > 0


async def test_toolkit_propose_promote_list_run(lab, registry):
    store = make_card(lab)
    store.create_card({"stream": "pil-control", "batch": 1, "title": "other", "card_id": "pil-control-b2"})
    R = Roles(lab, "auto")
    await setup_card(lab, R)
    await setup_card(lab, R, card="pil-control-b2", plugin=False)
    await R.refused("mechanism-analyzer", "nav_toolkit_propose", "is a built-in diagnostic", card_id=CARD,
                    name="rollout", description="x")
    await R.refused("mechanism-analyzer", "nav_toolkit_propose", "its plugins register: mean-speed", card_id=CARD,
                    name="turn-rate", description="x")
    # Another card cannot run the workspace diagnostic before it is promoted.
    await R.refused("mechanism-analyzer", "nav_diagnose", "unknown diagnostic 'mean-speed'",
                    card_id="pil-control-b2", seed=0, diagnostic="mean-speed")
    entry = await R.ok("mechanism-analyzer", "nav_toolkit_propose", card_id=CARD, name="mean-speed",
                       description="mean commanded vx; low values mean a hesitant policy")
    assert entry["state"] == "pending" and entry["proposed_by"] == "mechanism-analyzer"
    assert entry["registers"] == ["diagnostic/mean-speed"] and (lab / "toolkit" / "mean-speed.py").exists()
    assert (await R.ok("experiment-initial-analyzer", "nav_toolkit_list"))["result"][0]["name"] == "mean-speed"
    await R.refused("mechanism-analyzer", "nav_toolkit_promote", "not in the manifest of role 'mechanism-analyzer'",
                    name="mean-speed")
    assert (await R.ok("mechanism-analyzer", "nav_toolkit_list", state="promoted"))["result"] == []
    promoted = await R.ok("operator", "nav_toolkit_promote", name="mean-speed")
    assert promoted["state"] == "promoted" and promoted["promoted_by"] == "operator"
    await R.refused("operator", "nav_toolkit_promote", "promoted already", name="mean-speed")
    await R.refused("mechanism-analyzer", "nav_toolkit_propose", "promoted already", card_id=CARD,
                    name="mean-speed", description="again")
    listed = (await R.ok("experiment-initial-analyzer", "nav_toolkit_list", state="promoted"))["result"]
    assert [e["name"] for e in listed] == ["mean-speed"]
    # Now every analysing role can run it on any card: the job loads the toolkit file.
    job = await R.ok("experiment-initial-analyzer", "nav_diagnose", card_id="pil-control-b2", seed=0,
                     diagnostic="mean-speed", params={"episodes": 1})
    assert run_in_process(lab, job["id"]) == 0
    done = await R.ok("experiment-initial-analyzer", "nav_diagnostic_result", job_id=job["id"])
    assert done["state"] == "succeeded", done["error"]
    assert done["result"]["source"] == "toolkit/mean-speed.py"
    assert done["result"]["plugins_loaded"] == ["toolkit/mean-speed.py"]
    assert 0.0 <= done["result"]["result"]["mean_vx"] <= 1.5 and done["result"]["result"]["steps"] > 0


async def test_a_changed_toolkit_file_is_refused(lab, registry):
    make_card(lab)
    R = Roles(lab, "auto")
    await setup_card(lab, R)
    await R.ok("mechanism-analyzer", "nav_toolkit_propose", card_id=CARD, name="mean-speed", description="vx")
    (lab / "toolkit" / "mean-speed.py").write_text(PROBE + "\nimport os\n")
    await R.refused("operator", "nav_toolkit_promote", "missing or changed since it was proposed", name="mean-speed")
    assert JobQueue(lab).counts() == {"succeeded": 1}
