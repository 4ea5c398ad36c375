"""Each setting is described once, by its field of app.settings.Settings: the `trajpred serve`
options and the settings table of docs/API.md are made from the fields and held equal to them."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
from pathlib import Path

import pytest

from app import cli_serve
from app.settings import Settings, default_text, env_name, markdown_table, meaning, option_name

REPO = Path(__file__).resolve().parent.parent
API_DOC = REPO / "docs" / "API.md"
BEGIN = "<!-- settings table: `python -m app.settings --markdown` prints it; tests/test_settings_docs.py -->"
END = "<!-- end of the settings table -->"


def _serve_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser()
    cli_serve.configure(parser)
    return parser


def test_the_settings_table_of_the_api_docs_is_the_generated_one():
    text = API_DOC.read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1, f"{API_DOC} lost the marks around its settings table"
    documented = text.split(BEGIN, 1)[1].split(END, 1)[0].strip("\n") + "\n"
    assert documented == markdown_table(), (
        "docs/API.md's settings table differs from Settings: "
        "paste the output of `python -m app.settings --markdown` between its marks"
    )


def test_the_table_is_printed_by_the_module():
    done = subprocess.run(
        [sys.executable, "-m", "app.settings", "--markdown"], capture_output=True, text=True, cwd=REPO, check=True
    )
    assert done.stdout == markdown_table()


def test_there_is_one_serve_option_per_setting_with_its_type_description_and_default():
    actions = {a.dest: a for a in _serve_parser()._actions if a.dest != "help"}
    assert list(actions) == list(Settings.model_fields)
    for name, action in actions.items():
        field = Settings.model_fields[name]
        assert action.option_strings == [option_name(name)]
        assert action.default is None  # unset: the environment, then the field's default
        assert meaning(name) in action.help and default_text(name) in action.help and env_name(name) in action.help
        numeric = {int: int, float: float}.get(field.annotation, str)
        assert action.type is numeric, name


@pytest.mark.parametrize(
    ("argv", "given"),
    [
        (["--workers", "3", "--max-wait-ms", "0.5"], {"workers": 3, "max_wait_ms": 0.5}),
        (["--model-dir", "/m", "--log-level", "debug"], {"model_dir": Path("/m"), "log_level": "debug"}),
        (["--cors-origins", "https://a, https://b"], {"cors_origins": ["https://a", "https://b"]}),
    ],
)
def test_serve_options_become_the_settings(argv, given):
    args = vars(_serve_parser().parse_args(argv))
    settings = Settings(**{k: v for k, v in args.items() if v is not None})
    assert {k: getattr(settings, k) for k in given} == given


@pytest.mark.parametrize(
    ("name", "expected"),
    [
        ("model_dir", "unset"),
        ("workers", "2"),
        ("max_wait_ms", "0"),
        ("max_body_bytes", "4194304 (4 MiB)"),
        ("processes", "one per core this process may use, at most 64"),
        ("log_level", "info"),
    ],
)
def test_defaults_read_as_they_are(name, expected):
    assert default_text(name) == expected


def test_a_choice_lists_its_values():
    assert meaning("log_level").endswith("One of critical, error, warning, info, debug.")


def test_every_help_text_survives_argparse():
    # A stray % in a description would break `trajpred serve --help`.
    assert re.search(r"--api-key", _serve_parser().format_help())
