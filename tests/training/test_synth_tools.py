"""The SUMO programs are found in the installed eclipse-sumo package, with or without the
environment's bin directory on PATH, and a missing one is named with how to install it."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from app.cli import main
from training.synth import tools
from training.synth.network import build_network

BARE_PATH = "/usr/bin:/bin"  # what cron, a script or an IDE may give: no virtual environment's bin


@pytest.fixture
def bare_path(monkeypatch):
    monkeypatch.setenv("PATH", BARE_PATH)


@pytest.mark.parametrize("name", ["netconvert", "sumo"])
def test_each_tool_is_found_without_the_environment_on_path(bare_path, name):
    path = Path(tools.sumo_tool(name))
    assert path.is_absolute() and path.name == name
    done = subprocess.run([str(path), "--version"], capture_output=True, text=True, env=tools.tool_env())
    assert done.returncode == 0 and "Eclipse SUMO" in done.stdout, done.stderr


def test_the_network_builds_without_the_environment_on_path(bare_path, tmp_path):
    built = build_network(tmp_path)
    assert built.net_file.is_file()


@pytest.fixture
def no_sumo_package(monkeypatch):
    monkeypatch.setattr(tools, "sumo_home", lambda: None)


def test_a_missing_tool_is_named_with_how_to_install_it(no_sumo_package):
    with pytest.raises(tools.MissingToolError) as caught:
        tools.sumo_tool("netconvert")
    message = str(caught.value)
    assert "netconvert" in message and "eclipse-sumo" in message
    assert "pip install 'trajpred[train]'" in message and "eclipse-sumo==" in message


def test_a_missing_executable_in_the_package_is_named(monkeypatch, tmp_path):
    monkeypatch.setattr(tools, "sumo_home", lambda: tmp_path)  # a package without bin/
    with pytest.raises(tools.MissingToolError, match="has no executable bin/sumo"):
        tools.sumo_tool("sumo")


def test_synth_without_the_tools_says_so_in_one_line_on_stderr(no_sumo_package, tmp_path, capsys):
    assert main(["synth", "--out-dir", str(tmp_path / "out"), "--minutes-congested", "0"]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith("trajpred synth: netconvert not found: "), err
