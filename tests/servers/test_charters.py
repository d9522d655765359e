"""The role charters (prompts/*.md) and the manifest agree: a charter never tells its role to call a
tool the servers would refuse it, so an agent that follows its charter is never turned away."""

from __future__ import annotations

import re

import pytest

from servers.cli import defined_tools
from servers.roles import load_manifest

# A tool name as the charters write one: in backticks, with a server's prefix.
TOOL = re.compile(r"\b(?:nav|kkanbu|card|stream|note|proposal)_[a-z_]+\b")
CODE = re.compile(r"`([^`]*)`")


def named_tools(text: str) -> set[str]:
    return {name for span in CODE.findall(text) for name in TOOL.findall(span)}


@pytest.fixture(scope="module")
def manifest_and_tools():
    manifest = load_manifest()
    return manifest, defined_tools(manifest)


def callable_tools(manifest, defined, role: str, arm: str) -> set[str]:
    return set().union(*(manifest.allowed(role, arm, server, names) for server, names in defined.items()))


def test_the_tool_pattern_finds_what_a_charter_names():
    assert named_tools("1. `card_create` with stream; then `nav_job_status(job_id)`, not card_list") == {
        "card_create", "nav_job_status"}


def test_every_tool_a_charter_names_is_one_its_role_may_call(manifest_and_tools):
    manifest, defined = manifest_and_tools
    every = set().union(*defined.values())
    for role_name, role in sorted(manifest.roles.items()):
        named = named_tools((manifest.prompt_dir / role.prompt).read_text(encoding="utf-8"))
        assert named <= every, f"{role.prompt} names tools no server defines: {sorted(named - every)}"
        refused = named - callable_tools(manifest, defined, role_name, manifest.default_arm)
        assert not refused, (f"{role.prompt} tells {role_name} to call {sorted(refused)}, which its "
                             f"[roles.{role_name}.tools] in roles.toml does not list")


def test_only_the_denied_servers_tools_drop_out_in_another_arm(manifest_and_tools):
    # The charters say "in the with-kkanbu arm" where a step needs kkanbu; in the arm that removes a
    # server, only that server's tools may be out of reach.
    manifest, defined = manifest_and_tools
    for arm_name, arm in sorted(manifest.arms.items()):
        denied = set().union(*(defined.get(server, set()) for server in arm.deny_servers))
        for role_name, role in sorted(manifest.roles.items()):
            named = named_tools((manifest.prompt_dir / role.prompt).read_text(encoding="utf-8"))
            refused = named - callable_tools(manifest, defined, role_name, arm_name)
            assert refused <= denied, (arm_name, role_name, sorted(refused - denied))


def test_the_program_every_role_reads_names_only_real_tools(manifest_and_tools):
    manifest, defined = manifest_and_tools
    named = named_tools((manifest.prompt_dir / "program.md").read_text(encoding="utf-8"))
    assert named, "program.md names no tool: the pattern no longer matches how it writes them"
    assert named <= set().union(*defined.values())
