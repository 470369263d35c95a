"""Fixtures for the synthetic world's tests: one tiny world generated once per session, via the CLI."""

import json

import pytest
from synth_oracle import load_gt

from a2s_slam.synth import cli


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "tiny"
    assert cli.main(["--preset", "tiny", "--out", str(out), "--seed", "3", "--quiet"]) == 0
    return out


@pytest.fixture(scope="session")
def tiny_info(tiny_world):
    return json.loads((tiny_world / "world.json").read_text())


@pytest.fixture(scope="session")
def agent_gt(tiny_world, tiny_info):
    name = next(v["name"] for v in tiny_info["videos"] if not v["walkthrough"])
    return tiny_world / name, load_gt(tiny_world / name)
