"""The `trajpred` dispatcher: expected failures are one line on stderr and exit 2, never a
traceback; a subcommand is left out only when an optional extra is not installed."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from app import cli

REPO = Path(__file__).resolve().parent.parent


def _one_line_on_stderr(capsys, command: str) -> str:
    out, err = capsys.readouterr()
    assert out == "", out
    assert err.count("\n") == 1 and err.startswith(f"trajpred {command}: "), err
    assert "Traceback" not in err
    return err


@pytest.mark.parametrize(
    ("argv", "missing"),
    [
        (["evaluate", "--model", "/nonexistent", "--data", "x", "--out", "{tmp}/y"], "/nonexistent"),
        (["dataset", "--data", "/nonexistent.txt", "--out", "{tmp}/d"], "/nonexistent.txt"),
        (["train", "--data", "/nonexistent.txt", "--out", "{tmp}/x/1", "--no-evaluate"], "/nonexistent.txt"),
    ],
    ids=["evaluate", "dataset", "train"],
)
def test_a_missing_file_is_one_line_on_stderr_and_exit_2(argv, missing, tmp_path, capsys):
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert cli.main(argv) == 2
    assert missing in _one_line_on_stderr(capsys, argv[0])


def test_the_console_script_shows_no_traceback(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "app.cli", "evaluate", "--model", "/nonexistent", "--data", "x", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        cwd=REPO,
    )
    assert done.returncode == 2, done.stderr
    assert done.stdout == ""
    assert done.stderr.startswith("trajpred evaluate: ") and done.stderr.count("\n") == 1, done.stderr


class _Command:
    """A stand-in subcommand module whose run raises what it is given."""

    def __init__(self, error: BaseException):
        self.error = error

    def configure(self, parser) -> None:
        pass

    def run(self, args) -> int:
        raise self.error


@pytest.fixture
def failing(monkeypatch):
    """failing(error): `trajpred fail` raises error."""

    def install(error: BaseException) -> None:
        monkeypatch.setitem(cli.SUBCOMMANDS, "fail", ("tests.fail_command", "fails"))
        monkeypatch.setitem(sys.modules, "tests.fail_command", _Command(error))

    return install


@pytest.mark.parametrize(
    ("error", "message"),
    [
        (FileNotFoundError(2, "No such file or directory", "a.txt"), "[Errno 2] No such file or directory: 'a.txt'"),
        (ValueError("bad value\n  on two lines"), "bad value; on two lines"),
        (SystemExit("not enough vehicles"), "not enough vehicles"),
        (SystemExit("trajpred fail: said twice"), "said twice"),
    ],
    ids=["oserror", "valueerror-two-lines", "systemexit-message", "systemexit-prefixed"],
)
def test_expected_errors_are_reported_in_one_line(failing, capsys, error, message):
    failing(error)
    assert cli.main(["fail"]) == 2
    assert _one_line_on_stderr(capsys, "fail") == f"trajpred fail: {message}\n"


@pytest.mark.parametrize("error", [KeyError("bug"), RuntimeError("bug"), SystemExit(3)])
def test_unexpected_errors_and_exit_codes_pass_through(failing, error):
    failing(error)
    with pytest.raises(type(error)):
        cli.main(["fail"])


@pytest.fixture
def module_dir(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_a_subcommand_whose_extra_is_not_installed_is_left_out(module_dir, monkeypatch):
    (module_dir / "needs_extra_cmd.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'torch'\", name='torch.nn')\n"
    )
    monkeypatch.setitem(cli.SUBCOMMANDS, "needs-extra", ("needs_extra_cmd", "needs torch"))
    parser, modules = cli.build_parser()
    assert "needs-extra" not in modules and "serve" in modules


def test_an_install_without_the_training_package_serves_alone(module_dir, monkeypatch):
    # The serving image installs app/ alone: every training subcommand's package is missing whole.
    (module_dir / "no_training_cmd.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'training'\", name='training')\n"
    )
    monkeypatch.setitem(cli.SUBCOMMANDS, "train-like", ("no_training_cmd", "needs training/"))
    parser, modules = cli.build_parser()
    assert "train-like" not in modules and "serve" in modules


def test_a_broken_internal_import_is_an_error_not_a_missing_subcommand(module_dir, monkeypatch):
    (module_dir / "broken_cmd.py").write_text("import training.data.no_such_module\n")
    monkeypatch.setitem(cli.SUBCOMMANDS, "broken", ("broken_cmd", "imports a module that does not exist"))
    with pytest.raises(ModuleNotFoundError, match="no_such_module"):
        cli.build_parser()


def test_the_optional_modules_are_those_of_the_train_extra():
    extras = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    distributions = {r.split("==")[0].split(";")[0].strip() for r in extras["train"]}
    import_names = {"eclipse-sumo": "sumo", "scikit-learn": "sklearn"}  # distributions whose module is named otherwise
    assert cli.OPTIONAL_MODULES == {import_names.get(d, d.replace("-", "_")) for d in distributions}


def test_invalid_service_settings_are_one_line_naming_each(capsys):
    assert cli.main(["serve", "--port", "70000", "--workers", "0"]) == 2
    err = _one_line_on_stderr(capsys, "serve")
    assert "port (--port or TRAJPRED_PORT)" in err and "workers (--workers or TRAJPRED_WORKERS)" in err


class _Recorder:
    """A subcommand that keeps the args it ran with."""

    def configure(self, parser) -> None:
        parser.add_argument("--data", nargs="+")

    def run(self, args) -> int:
        self.args = args
        return 0


def test_the_recorded_command_is_the_callers_shell_quoted(monkeypatch):
    recorder = _Recorder()
    monkeypatch.setitem(cli.SUBCOMMANDS, "record", ("tests.record_command", "records"))
    monkeypatch.setitem(sys.modules, "tests.record_command", recorder)
    monkeypatch.setattr(sys, "argv", ["trajpred", "something", "else"])  # must not be what is recorded
    assert cli.main(["record", "--data", "my file.txt", "b.txt"]) == 0
    assert recorder.args.command_line == "trajpred record --data 'my file.txt' b.txt"
