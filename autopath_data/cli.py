"""The command-line layer shared by ``autopath-gen``, ``autopath-data`` and ``autopath-train``.

Every program builds its parser with :func:`root_parser` (``--version``, no abbreviated
options, defaults shown in help, one-line usage errors), adds one subparser per command with
:func:`add_command` (each with an example in its help) and runs through :func:`run_main`,
which turns bad input into one line on stderr and a status:

- usage error (unknown command or flag, bad value): ``prog: error: ...``, status 2;
- :class:`~autopath_data.errors.AutoPathError` or :class:`OSError`: ``prog: error: ...``, 2;
- Ctrl-C (or a :class:`KeyboardInterrupt` that carries ``.signum``, e.g. SIGTERM):
  ``prog: interrupted after N s``, status 128 + the signal number (130 for SIGINT);
- otherwise the command's own status (``func(args) -> int``).

Shared flag rules: the dataset a command reads is the positional ``DATASET``
(:func:`add_dataset`), a file or folder it writes is ``--out``, ``--no-progress`` turns
the progress bar off (:func:`add_no_progress`), ``--set KEY=VALUE`` overrides a setting.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import textwrap
import time
import warnings
from collections.abc import Callable, Iterator, Sequence

from autopath_data import __version__
from autopath_data.errors import AutoPathError

USAGE_ERROR = 2  # status of a usage error and of bad input (AutoPathError, OSError)


# ------------------------------------------------------------------------ messages
def one_line(text: str) -> str:
    """The first non-blank line of ``text``, runs of blanks collapsed ("" for blank text)."""
    lines = str(text).strip().splitlines()
    return " ".join(lines[0].split()) if lines else ""


def error_line(e: BaseException) -> str:
    """An error's message as one line (its first line; the error's type name when it has no
    message)."""
    return one_line(str(e)) or type(e).__name__


def os_error_line(e: OSError) -> str:
    """``path: reason`` for an OSError (one line, naming the file when the error has one)."""
    what = e.strerror or error_line(e)
    names = [n for n in (e.filename, getattr(e, "filename2", None)) if n]
    return f"{' -> '.join(map(str, names))}: {what}" if names else what


@contextlib.contextmanager
def quiet_zarr() -> Iterator[None]:
    """Silence zarr's notice that our numcodecs codecs are outside the v3 spec (printed for
    every array opened), so that stderr carries only our own one-line errors."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Numcodecs codecs are not in the Zarr")
        yield


# ------------------------------------------------------------------------- parsers
class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs are wrapped paragraph by paragraph, but indented lines (the
    command lines of an example) keep their lines; an option that takes a value shows its
    default, unless it has none (None, empty), is required, or its help already says it."""

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        out: list[str] = []
        para: list[str] = []

        def flush() -> None:
            if para:
                out.append(
                    textwrap.fill(
                        " ".join(para),
                        width,
                        initial_indent=indent,
                        subsequent_indent=indent,
                        break_on_hyphens=False,  # never split "--deep" or "re-check"
                    )
                )
                para.clear()

        for line in text.splitlines():
            if not line.strip() or line[:1].isspace():
                flush()
                out.append(indent + line if line.strip() else "")
            else:
                para.append(line.strip())
        flush()
        return "\n".join(out)

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or "default" in text.lower()
            or action.required
            or action.nargs == 0  # on/off flags: off unless given
            or default is None
            or default is argparse.SUPPRESS
            or (isinstance(default, (list, tuple, str)) and not default)
        ):
            return text
        return f"{text} (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser that never accepts abbreviated options (``--path`` is not
    ``--paths``), shows defaults in help and reports usage errors as one line on stderr with
    status 2. Subparsers made with ``add_subparsers`` are of the same class."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs["allow_abbrev"] = False
        kwargs.setdefault("formatter_class", HelpFormatter)
        add_help = kwargs.pop("add_help", True)
        super().__init__(*args, add_help=False, **kwargs)
        if add_help:  # argparse's own, but with its help as a sentence like every other flag's
            self.add_argument(
                "-h",
                "--help",
                action="help",
                default=argparse.SUPPRESS,
                help="Show this help message and exit.",
            )
        self._after_parse: list[Callable[[Parser, argparse.Namespace], None]] = []

    def error(self, message: str):
        print(f"{self.prog}: error: {one_line(message)}", file=sys.stderr)
        raise SystemExit(USAGE_ERROR)

    def after_parse(self, check: Callable[[Parser, argparse.Namespace], None]) -> None:
        """Run ``check(parser, namespace)`` once this parser has parsed its arguments (it may
        fix up the namespace or call ``parser.error``)."""
        self._after_parse.append(check)

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        for check in self._after_parse:
            check(self, namespace)
        return namespace, extras


def root_parser(prog: str, description: str, epilog: str | None = None) -> Parser:
    """The top-level parser of a program, with ``--version`` (``prog <package version>``)."""
    parser = Parser(prog=prog, description=description, epilog=epilog)
    parser.add_argument(
        "--version",
        action="version",
        version=f"{prog} {__version__}",
        help="Print the program's name and version, then exit.",
    )
    return parser


def subcommands(parser: argparse.ArgumentParser) -> argparse._SubParsersAction:
    """The (required) subcommands of ``parser``; the chosen name is ``args.command``."""
    return parser.add_subparsers(
        dest="command",
        required=True,
        metavar="COMMAND",
        title="commands",
        help=f"Run '{parser.prog} COMMAND --help' for a command's options and an example.",
    )


def add_command(
    subparsers: argparse._SubParsersAction,
    name: str,
    *,
    help: str,
    example: str | Sequence[str],
    description: str | None = None,
) -> Parser:
    """A subcommand whose help ends with ``example:`` and the given command line(s).
    ``help`` is the one-line summary in the program's list; ``description`` (default: the
    summary) opens the command's own help."""
    examples = [example] if isinstance(example, str) else list(example)
    label = "example:" if len(examples) == 1 else "examples:"
    epilog = label + "\n" + "\n".join(f"  {e}" for e in examples)
    return subparsers.add_parser(name, help=help, description=description or help, epilog=epilog)


def add_dataset(parser: Parser, *, option: str | None = None) -> None:
    """The positional ``DATASET`` (the store a command reads) as ``args.dataset``. With
    ``option`` (e.g. ``"--data"``) the old option spelling is accepted too; one of the two
    must be given, not both with different values."""
    text = "Dataset store to read: a directory, or an fsspec URL (memory://, s3://, ...)."
    if option is None:
        parser.add_argument("dataset", metavar="DATASET", help=text)
        return
    parser.add_argument(
        "dataset",
        metavar="DATASET",
        nargs="?",
        default=None,
        help=f"{text} Required, here or as {option} DATASET.",
    )
    dest = "_dataset_" + option.lstrip("-").replace("-", "_")
    parser.add_argument(
        option,
        dest=dest,
        metavar="DATASET",
        default=None,
        help="The same as the positional DATASET (the older spelling, still accepted).",
    )

    def merge(p: Parser, ns: argparse.Namespace) -> None:
        given, old = ns.dataset, getattr(ns, dest, None)
        if given is not None and old is not None and given != old:
            p.error(f"the dataset is given twice ({given} and {option} {old}); give it once")
        if given is None and old is None:
            p.error("the following arguments are required: DATASET")
        ns.dataset = given if given is not None else old
        if hasattr(ns, dest):
            delattr(ns, dest)

    parser.after_parse(merge)


def add_out(parser: argparse.ArgumentParser, help: str, *, metavar: str = "DIR") -> None:
    """The required ``--out`` (the file or folder a command writes) as ``args.out``."""
    parser.add_argument("--out", required=True, metavar=metavar, help=help)


def add_overrides(parser: argparse.ArgumentParser, help: str, *, dest: str = "set") -> None:
    """``--set KEY=VALUE`` (repeatable) as the list ``args.<dest>`` (empty when not given);
    ``help`` says what it overrides, with an example."""
    parser.add_argument(
        "--set", dest=dest, action="append", default=[], metavar="KEY=VALUE", help=help
    )


def add_no_progress(parser: argparse.ArgumentParser, *aliases: str) -> None:
    """``--no-progress`` (and any old spellings in ``aliases``) as ``args.no_progress``."""
    parser.add_argument(
        "--no-progress",
        *aliases,
        dest="no_progress",
        action="store_true",
        help="Do not show a progress bar.",
    )


# --------------------------------------------------------------------------- running
def run_main(prog: str, parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> int:
    """Parse ``argv`` with ``parser`` and run ``args.func(args)``; returns the exit status.

    Usage errors and ``--help`` / ``--version`` return their status (2 and 0) instead of
    raising SystemExit; AutoPathError and OSError print one line ``prog: error: ...`` and
    return 2; KeyboardInterrupt prints ``prog: interrupted after N s`` and returns
    128 + its ``signum`` (SIGINT when it has none). zarr's codec notices are silenced."""
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as e:  # usage error (2, one line) or --help / --version (0)
        return e.code if isinstance(e.code, int) else USAGE_ERROR
    t0 = time.time()
    try:
        with quiet_zarr():
            return int(args.func(args) or 0)
    except AutoPathError as e:
        print(f"{prog}: error: {error_line(e)}", file=sys.stderr)
        return USAGE_ERROR
    except OSError as e:  # a missing, unreadable or unwritable path
        print(f"{prog}: error: {os_error_line(e)}", file=sys.stderr)
        return USAGE_ERROR
    except KeyboardInterrupt as e:
        signum = int(getattr(e, "signum", None) or signal.SIGINT)
        print(f"{prog}: interrupted after {time.time() - t0:.0f} s", file=sys.stderr)
        return 128 + signum
