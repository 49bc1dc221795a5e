"""What the command lines share: their name, one way to fail, one way to be quiet.

Every command runs both as ``python -m mi_claygs.<command>`` and as the console script
``mi-claygs-<command>`` (``pyproject.toml``'s ``[project.scripts]``), with the same flags;
:func:`prog` names it the way it was started. An error is one line, ``<prog>: error: <what and
the fix>`` (argparse's own, such as an unknown choice, end with where to look: ``--help``), and
exits with status 2. ``--quiet`` (``-q``) is the one spelling of "no progress bars, no report".
"""

from __future__ import annotations

import argparse
import os
import sys
from typing import Callable, NoReturn, Sequence

#: The commands and their modules: ``mi-claygs-<name>`` runs ``<module>:main``.
COMMANDS: dict[str, str] = {
    "optimize": "mi_claygs.optimize",
    "evaluate": "mi_claygs.evaluate",
    "synth": "mi_claygs.synth.__main__",
    "render": "mi_claygs.render.__main__",
    "export": "mi_claygs.export.__main__",
    "validate": "mi_claygs.validate",
    "pairs": "mi_claygs.pairs",
    "translate": "mi_claygs.translate",
    "finetune": "mi_claygs.clay.finetune",
    "compare": "mi_claygs.compare",
}


def prog(command: str) -> str:
    """``mi-claygs-<command>`` when started as the console script, else ``python -m ...``."""
    started = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else ""
    script = f"mi-claygs-{command}"
    if started == script:
        return script
    module = COMMANDS[command].removesuffix(".__main__")
    return f"python -m {module}"


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line (no usage block first)."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"{message} (see {self.prog} --help)")


def fail(name: str, message: str) -> NoReturn:
    """Prints ``<name>: error: <message>`` to stderr and exits with status 2."""
    print(f"{name}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def add_quiet(parser: argparse.ArgumentParser, what: str, *,
              aliases: Sequence[str] = ()) -> None:
    """Adds ``-q/--quiet`` (help: ``what``) and, hidden from ``--help``, older spellings of it."""
    parser.add_argument("-q", "--quiet", action="store_true", help=what)
    for alias in aliases:
        parser.add_argument(alias, dest="quiet", action="store_true", help=argparse.SUPPRESS)


def add_debug(parser: argparse.ArgumentParser) -> None:
    """Adds ``--debug``: show the traceback of an unexpected error instead of its one line."""
    parser.add_argument("--debug", action="store_true",
                        help="on an unexpected error, show the traceback (for a bug report)")


def unexpected(name: str, exc: BaseException, debug: bool) -> NoReturn:
    """The one line of an error the command did not foresee (a Mitsuba plugin's message taken out
    of the traceback Mitsuba wraps it in), or, with ``--debug``, the error itself."""
    if debug:
        raise exc
    from .properties import plugin_error_message

    fail(name, f"{plugin_error_message(exc)} ({type(exc).__name__}; --debug shows where)")


def guarded(name: str, run: Callable[[], int], *, debug: bool, interrupted: str = "interrupted") -> int:
    """Runs a command's body: Ctrl-C prints ``name: interrupted`` (or ``interrupted``'s words) and
    returns 130; a :func:`fail` passes through; any other error is :func:`unexpected`'s one line."""
    try:
        return run()
    except KeyboardInterrupt:
        print(f"{name}: {interrupted}", file=sys.stderr)
        return 130
    except SystemExit:
        raise
    except Exception as err:   # noqa: BLE001 - one line, or the traceback with --debug
        unexpected(name, err, debug)
