"""The shared command-line layer (autopath_data.cli) as seen through all three programs:
abbreviations refused, --version, one-line errors with status 2, signals, help texts."""

from __future__ import annotations

import argparse
import errno
import signal
import subprocess
import sys
from pathlib import Path

import pytest

import autopath_data
from autopath_data import cli as base
from autopath_data.errors import ConfigError
from autopath_data.inspect import cli as data_cli
from autopath_data.pipeline import cli as gen_cli
from autopath_data.train import cli as train_cli

PROGRAMS = {
    "autopath-gen": gen_cli,
    "autopath-data": data_cli,
    "autopath-train": train_cli,
}
# for each program: (module whose function the command calls, function name, argv)
COMMANDS = {
    "autopath-gen": ("autopath_data.pipeline.cli", "cmd_list", ["list"]),
    "autopath-data": ("autopath_data.inspect.dataset_cmd", "_cmd_info", ["info", "DS"]),
    "autopath-train": ("autopath_data.train.cli", "_eval", ["eval", "DS", "--ckpt", "c.pt"]),
}


def _one_line(capsys, prog: str, needle: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(f"{prog}") and ": error: " in err[0] and needle in err[0], err
    return err[0]


def _parsers(parser: argparse.ArgumentParser, path=()):
    """(command path, parser) for a program's parser and every subparser under it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _all_subcommands():
    for prog, mod in PROGRAMS.items():
        for path, p in _parsers(mod.build_parser()):
            if path:
                yield pytest.param(prog, path, p, id=f"{prog}-{'-'.join(path)}")


# ------------------------------------------------------------------ parsing
@pytest.mark.parametrize("prog", PROGRAMS)
def test_every_parser_refuses_abbreviations(prog):
    for path, p in _parsers(PROGRAMS[prog].build_parser()):
        assert p.allow_abbrev is False, (prog, path)
        assert isinstance(p, base.Parser), (prog, path)


@pytest.mark.parametrize(
    "prog, argv, needle",
    [
        ("autopath-gen", ["run", "paper", "--paths", "4", "--out", "o", "--path", "10"], "--path"),
        ("autopath-gen", ["run", "paper", "--paths", "4", "--out", "o", "--work", "1"], "--work"),
        ("autopath-data", ["validate", "DS", "--dee"], "--dee"),
        ("autopath-data", ["world", "rects", "--out", "o", "--res", "0.1"], "--res"),
        ("autopath-train", ["stage1", "DS", "--out", "o", "--epoch", "3"], "--epoch"),
        ("autopath-train", ["stage1", "--dat", "DS", "--out", "o"], "--dat"),
    ],
)
def test_abbreviated_flags_are_usage_errors(prog, argv, needle, capsys, tmp_path):
    argv = [a.replace("o", str(tmp_path / "o")) if a == "o" else a for a in argv]
    assert PROGRAMS[prog].main(argv) == 2
    line = _one_line(capsys, prog, "unrecognized arguments")
    assert needle in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("prog", PROGRAMS)
def test_version(prog, capsys):
    assert PROGRAMS[prog].main(["--version"]) == 0
    assert capsys.readouterr().out == f"{prog} {autopath_data.__version__}\n"


def test_console_scripts_print_their_version():
    bindir = Path(sys.executable).parent
    for prog in PROGRAMS:
        r = subprocess.run(
            [str(bindir / prog), "--version"], capture_output=True, text=True, timeout=120
        )
        assert r.returncode == 0 and r.stdout == f"{prog} {autopath_data.__version__}\n", r


@pytest.mark.parametrize(
    "prog, argv, needle",
    [
        ("autopath-gen", [], "required: COMMAND"),
        ("autopath-gen", ["frobnicate"], "invalid choice"),
        ("autopath-gen", ["run", "paper", "--out", "o"], "required: --paths"),
        ("autopath-gen", ["run", "paper", "--paths", "x", "--out", "o"], "invalid int value"),
        ("autopath-data", ["frobnicate"], "invalid choice"),
        ("autopath-data", ["info"], "required: DATASET"),
        ("autopath-data", ["show", "DS", "--out", "x.png"], "required: --index"),
        ("autopath-train", ["stage1", "--out", "o"], "required: DATASET"),
        ("autopath-train", ["eval", "DS"], "required: --ckpt"),
        ("autopath-train", ["eval", "A", "--data", "B", "--ckpt", "c"], "given twice"),
    ],
)
def test_usage_errors_are_one_line_exit_2(prog, argv, needle, capsys):
    assert PROGRAMS[prog].main(argv) == 2
    _one_line(capsys, prog, needle)


@pytest.mark.parametrize("prog", PROGRAMS)
def test_bad_input_is_one_line_exit_2(prog, tmp_path, capsys):
    missing = str(tmp_path / "missing")
    argv = {
        "autopath-gen": ["run", missing + ".toml", "--paths", "4", "--out", str(tmp_path / "o")],
        "autopath-data": ["info", missing],
        "autopath-train": ["stage1", missing, "--out", str(tmp_path / "o"), "--device", "cpu"],
    }[prog]
    assert PROGRAMS[prog].main(argv) == 2
    _one_line(capsys, prog, "missing")


@pytest.mark.parametrize("prog", PROGRAMS)
def test_os_error_is_one_line_exit_2(prog, monkeypatch, capsys):
    module, func, argv = COMMANDS[prog]

    def fail(args):
        raise PermissionError(errno.EACCES, "Permission denied", "/data/locked")

    monkeypatch.setattr(f"{module}.{func}", fail)
    assert PROGRAMS[prog].main(argv) == 2
    assert _one_line(capsys, prog, "") == f"{prog}: error: /data/locked: Permission denied"


@pytest.mark.parametrize("prog", PROGRAMS)
def test_multi_line_error_messages_keep_their_first_line(prog, monkeypatch, capsys):
    module, func, argv = COMMANDS[prog]

    def fail(args):
        raise ConfigError("stage1.lr", "must be > 0,   got -1\n  (a long second line)")

    monkeypatch.setattr(f"{module}.{func}", fail)
    assert PROGRAMS[prog].main(argv) == 2
    assert _one_line(capsys, prog, "") == f"{prog}: error: stage1.lr: must be > 0, got -1"


class _Terminated(KeyboardInterrupt):
    """Like autopath_data.pipeline.executors.Terminated: an interrupt naming its signal."""

    def __init__(self, signum: int):
        self.signum = signum
        super().__init__(f"signal {signum}")


@pytest.mark.parametrize("prog", PROGRAMS)
@pytest.mark.parametrize(
    "exc, status",
    [(KeyboardInterrupt(), 130), (_Terminated(signal.SIGTERM), 143), (_Terminated(1), 129)],
)
def test_interrupts_exit_128_plus_the_signal(prog, exc, status, monkeypatch, capsys):
    module, func, argv = COMMANDS[prog]

    def stop(args):
        raise exc

    monkeypatch.setattr(f"{module}.{func}", stop)
    assert PROGRAMS[prog].main(argv) == status
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{prog}: interrupted after "), err


def test_run_main_returns_the_command_status(capsys):
    parser = base.root_parser("autopath-x", "A test program.")
    sub = base.subcommands(parser)
    p = base.add_command(sub, "go", help="Go somewhere.", example="autopath-x go")
    p.set_defaults(func=lambda args: 7)
    assert base.run_main("autopath-x", parser, ["go"]) == 7
    assert base.run_main("autopath-x", parser, ["--help"]) == 0
    assert "example:\n  autopath-x go" in p.format_help()
    capsys.readouterr()
    assert base.run_main("autopath-x", parser, ["go", "--g"]) == 2
    _one_line(capsys, "autopath-x", "unrecognized arguments: --g")


def test_pipeline_terminated_carries_its_signal():
    from autopath_data.pipeline.executors import Terminated

    assert isinstance(Terminated(signal.SIGTERM), KeyboardInterrupt)
    assert Terminated(signal.SIGTERM).signum == signal.SIGTERM


# ---------------------------------------------------------- shared flags
@pytest.mark.parametrize("sub", ["stage1", "eval"])
def test_train_dataset_is_positional_and_data_still_works(sub):
    parser = train_cli.build_parser()
    extra = ["--out", "o"] if sub == "stage1" else ["--ckpt", "c.pt"]
    new = parser.parse_args([sub, "DS", *extra])
    old = parser.parse_args([sub, "--data", "DS", *extra])
    late = parser.parse_args([sub, *extra, "DS"])
    same = parser.parse_args([sub, "DS", "--data", "DS", *extra])
    assert new.dataset == old.dataset == late.dataset == same.dataset == "DS"
    assert vars(new) == vars(old)


def test_no_progress_everywhere_quiet_kept():
    gen = gen_cli.build_parser()
    assert gen.parse_args(
        ["run", "paper", "--paths", "1", "--out", "o", "--no-progress"]
    ).no_progress
    train = train_cli.build_parser()
    for flag in ("--no-progress", "--quiet"):
        assert train.parse_args(["stage1", "DS", "--out", "o", flag]).no_progress
    assert not train.parse_args(["stage1", "DS", "--out", "o"]).no_progress


def test_train_help_quotes_the_config_defaults():
    from autopath_data.train.stage1 import Stage1Config

    cfg = Stage1Config()
    text = " ".join(dict(_parsers(train_cli.build_parser()))[("stage1",)].format_help().split())
    assert f"Stage1Config's ({cfg.epochs})" in text
    assert f"Stage1Config's ({cfg.batch_size})" in text
    assert f"Stage1Config's ({cfg.max_steps}: run every epoch)" in text
    assert f"Stage1Config's ({cfg.device})" in text


# ------------------------------------------------------------------- help
def _flat(text: str) -> str:
    return " ".join(text.split())


@pytest.mark.parametrize("prog, path, parser", list(_all_subcommands()))
def test_help_has_an_example_defaults_and_sentences(prog, path, parser):
    text = parser.format_help()
    assert "`" not in text, text
    assert f"example{'s' if 'examples:' in text else ''}:\n  {prog} {' '.join(path)}" in text
    flat = _flat(text)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        name = "/".join(action.option_strings) or action.dest
        assert action.help, (prog, path, name)
        help_text = _flat(action.help)
        assert help_text[0].isupper() and help_text.endswith("."), (prog, path, name, help_text)
        assert help_text in flat, (prog, path, name)
        default = action.default
        if (
            action.nargs != 0
            and not action.required
            and default not in (None, argparse.SUPPRESS, [], "")
            and "default" not in help_text.lower()
        ):
            assert f"{help_text} (default: {default})" in flat, (prog, path, name)


@pytest.mark.parametrize("prog", PROGRAMS)
def test_top_level_help_lists_commands_with_an_example(prog):
    text = PROGRAMS[prog].build_parser().format_help()
    assert "`" not in text
    assert "--version" in text and f"example:\n  {prog} " in text
    for path, _ in _parsers(PROGRAMS[prog].build_parser()):
        if len(path) == 1:
            assert path[0] in text


def test_plots_and_dataset_cmd_do_not_import_each_other():
    code = (
        "import sys, autopath_data.inspect.plots as p; "
        "assert 'autopath_data.inspect.dataset_cmd' not in sys.modules, 'a cycle'; "
        "from autopath_data.inspect.common import canonical_segment; "
        "import autopath_data.inspect.dataset_cmd as d; "
        "assert p.canonical_segment is d.canonical_segment is canonical_segment"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
