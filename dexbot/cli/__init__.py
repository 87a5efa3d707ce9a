"""The `dexbot` command line: one subcommand per job, each implemented in its own module.

Each subcommand module exposes `configure(parser: argparse.ArgumentParser) -> None` and
`run(args: argparse.Namespace) -> int`. Only the module of the subcommand being run is imported
(so `dexbot --help` lists the commands without loading MuJoCo, casadi or the SDK). Errors
derived from `DexbotError` end the program with a non-zero status and the message on the last
line of stderr.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
import sys
import warnings

from dexbot.driver.interrupts import (
    Interrupted,
    checkpoint,
    handling_signals,
    swallowed,
    trace_phase,
)
from dexbot.errors import DexbotError, DexbotWarning

# name -> (module, one-line help). Nested commands ("hand info") use a space.
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "hand info": ("dexbot.cli.hand", "print each joint's servo and effective limits"),
    "grasp": ("dexbot.cli.grasp", "make a task's grasp from a grasp spec (IK onto the object)"),
    "plan": ("dexbot.cli.plan", "plan a manipulation task into a trajectory file"),
    "mockbus": ("dexbot.cli.mockbus", "serve a simulated Dynamixel chain on a pseudo-terminal"),
    "play": ("dexbot.cli.play", "stream a trajectory to the hand (or the mock bus)"),
    "bridge": ("dexbot.cli.bridge", "stream live targets from another program to the hand"),
    "log summary": ("dexbot.cli.log", "summarise a playback log"),
    "validate": ("dexbot.cli.validate", "execute a plan in MuJoCo and measure its error"),
    "demo": ("dexbot.cli.demo", "plan, validate and play the default task; write a report"),
    "view": ("dexbot.cli.view", "replay a plan in MuJoCo's interactive viewer"),
    "batch": ("dexbot.cli.batch", "plan and validate many variants of a task on Ray"),
}


def _selected(argv: list[str]) -> str | None:
    """The subcommand `argv` names (its leading words), or None when it names none."""
    words = [a for a in argv if not a.startswith("-")]
    for name in SUBCOMMANDS:
        n = len(name.split())
        if words[:n] == name.split() and argv[:n] == words[:n]:
            return name
    return None


def build_parser(argv: list[str] | None = None) -> argparse.ArgumentParser:
    """The parser; the arguments of only the subcommand `argv` selects (all when None)."""
    parser = argparse.ArgumentParser(
        prog="dexbot",
        description="Physically planned dexterous manipulation for Dynamixel robot hands.",
    )
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    chosen = None if argv is None else _selected(argv)
    groups: dict[str, argparse._SubParsersAction] = {}
    for name, (module_name, help_text) in SUBCOMMANDS.items():
        words = name.split()
        if len(words) == 1:
            p = sub.add_parser(words[0], help=help_text, description=help_text)
        else:
            if words[0] not in groups:
                group = sub.add_parser(words[0], help=f"{words[0]} commands")
                groups[words[0]] = group.add_subparsers(dest=f"{words[0]}_command", metavar="SUB")
                groups[words[0]].required = True
            p = groups[words[0]].add_parser(words[1], help=help_text, description=help_text)
        if argv is None or name == chosen:
            module = importlib.import_module(module_name)
            module.configure(p)
            p.set_defaults(_run=module.run)
    return parser


def _version() -> str:
    from dexbot import __version__

    return f"dexbot {__version__}"


def _default_gl_backend() -> None:
    """Offscreen rendering without a display: MuJoCo's OSMesa backend (Debian's libosmesa6).

    MuJoCo reads MUJOCO_GL when it is imported, so this runs before any subcommand loads it.
    """
    headless = sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    )
    if headless:
        os.environ.setdefault("MUJOCO_GL", "osmesa")


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; its exit status.

    SIGINT, SIGTERM and SIGHUP are handled from the first line on (`dexbot.driver.interrupts`):
    one that arrives before playback takes charge of it (while modules load, files are read or
    the mock bus starts) ends the program with one line and 128 + the signal's number, before
    anything was sent to a servo; from then on playback defers it to its safe end.
    """
    with handling_signals():
        try:
            return _run(argv)
        except Interrupted as exc:  # the first signal, arriving while an exit path of _run
            _say(f"dexbot: {exc.describe()}")  # printed its line (later ones only record)
            return exc.exit_status


def _run(argv: list[str] | None) -> int:
    """`main` inside its signal handling: the subcommand, and one line for each way it ends."""
    try:
        trace_phase("import")
        _default_gl_backend()
        _one_line_warnings()
        argv = sys.argv[1:] if argv is None else list(argv)
        parser = build_parser(argv)
        args = parser.parse_args(argv)
        status = int(args._run(args) or 0)
        checkpoint()  # a signal whose raise Python swallowed is not lost
        return status
    except DexbotError as exc:
        _say(f"dexbot: error: {exc}")
        return _or_swallowed_signal(2, swallowed())
    except Interrupted as exc:
        if not exc.context:
            exc.context = "nothing was sent to a servo"
        _say(f"dexbot: {exc.describe()}")
        return exc.exit_status
    except KeyboardInterrupt:  # a Ctrl-C the handlers did not see (another thread's)
        _say("dexbot: interrupted by SIGINT (Ctrl-C)")
        return 130
    except BrokenPipeError:  # stdout's reader went away (`dexbot hand info | head`)
        _silence_stdout()
        return _or_swallowed_signal(128 + 13, swallowed())  # 141: as a SIGPIPE kill


def _or_swallowed_signal(status: int, signum: int | None) -> int:
    """`status`, or, where a signal came first whose raise Python swallowed (`signum`: an exit
    path that ended the run before the next checkpoint), its line and 128 + its number."""
    if signum is None:
        return status
    stop = Interrupted(signum)
    _say(f"dexbot: {stop.describe()}")
    return stop.exit_status


def _one_line_warnings() -> None:
    """dexbot's own warnings as `dexbot: warning: MESSAGE` on stderr (no source line); others as
    Python shows them."""
    if getattr(warnings.showwarning, "dexbot_one_line", False):
        return
    default = warnings.showwarning

    def show(message, category, filename, lineno, file=None, line=None):  # type: ignore[no-untyped-def]
        if issubclass(category, DexbotWarning):
            _say(f"dexbot: warning: {message}")
        else:
            default(message, category, filename, lineno, file, line)

    show.dexbot_one_line = True  # type: ignore[attr-defined]
    warnings.showwarning = show


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush does not fail again."""
    with contextlib.suppress(OSError, ValueError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


def _say(line: str) -> None:
    """The last line, on stderr (after what stdout holds); a closed terminal is no error."""
    with contextlib.suppress(OSError, ValueError):
        sys.stdout.flush()
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr, flush=True)
