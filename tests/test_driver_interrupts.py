"""`dexbot.driver.interrupts` in-process: a raised `Interrupted` that Python swallows (it landed
in a weakref callback of the import machinery: "Exception ignored in ...", seen in CI when a
SIGINT arrived while `dexbot play` imported its modules) stays pending and is raised again at
the next checkpoint, so the run stops before any port opens instead of playing on."""

from __future__ import annotations

import gc
import signal
import sys
import weakref

import pytest

from dexbot.driver import interrupts


class _Thing:
    pass


def _swallow(signum: int) -> None:
    """Run the signal handler inside a weakref callback, where Python swallows its raise."""
    thing = _Thing()
    ref = weakref.ref(thing, lambda _ref: interrupts._handler(signum, None))
    del thing
    gc.collect()
    assert ref() is None


def test_a_swallowed_signal_is_raised_at_the_next_checkpoint(capsys):
    with interrupts.handling_signals():
        _swallow(signal.SIGTERM)
        assert "Exception ignored" not in capsys.readouterr().err  # the hook took it
        with pytest.raises(interrupts.Interrupted) as caught:
            interrupts.checkpoint()
        assert caught.value.signum == signal.SIGTERM
        interrupts.checkpoint()  # raised once, not twice


def test_a_swallowed_signal_stops_before_a_deferred_block_begins():
    entered = False
    with interrupts.handling_signals():
        _swallow(signal.SIGINT)
        with pytest.raises(interrupts.Interrupted) as caught, interrupts.deferred():
            entered = True
    assert not entered
    assert caught.value.exit_status == 130


def test_a_signal_that_was_raised_normally_is_not_raised_again():
    with interrupts.handling_signals():
        with pytest.raises(interrupts.Interrupted):
            interrupts._handler(signal.SIGHUP, None)
        interrupts.checkpoint()
        with interrupts.deferred():
            pass


def test_other_unraisable_exceptions_still_reach_the_previous_hook(monkeypatch):
    seen: list[BaseException | None] = []
    monkeypatch.setattr("sys.unraisablehook", lambda args: seen.append(args.exc_value))

    def fail(_ref):
        raise ValueError("a callback's own error")

    with interrupts.handling_signals():
        thing = _Thing()
        ref = weakref.ref(thing, fail)
        del thing
        gc.collect()
        assert ref() is None
        interrupts.checkpoint()  # nothing pending
    assert [type(e) for e in seen] == [ValueError]
    assert sys.unraisablehook is not None and sys.unraisablehook.__name__ == "<lambda>"


def test_a_swallowed_signal_is_reported_when_an_error_ends_the_run_first(monkeypatch, capsys):
    """A SIGTERM swallowed while a subcommand ran (no checkpoint since), then that subcommand
    fails: the error line, then the signal's, and the signal's exit status (not 2)."""
    from dexbot.cli import main
    from dexbot.errors import DexbotError

    def run(_args):
        _swallow(signal.SIGTERM)
        raise DexbotError("the plan names no task")

    monkeypatch.setattr("dexbot.cli.log.run", run)
    status = main(["log", "summary", "x.playlog"])
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dexbot: error: the plan names no task", "dexbot: interrupted by SIGTERM"]
    assert status == 143
    interrupts.checkpoint()  # taken: nothing pending afterwards



def test_a_signal_while_an_error_line_is_printed_ends_with_one_more_line(monkeypatch, capsys):
    """The first SIGINT arrives (a real one, through the handler) while `dexbot` prints the error
    line that ends the run: no traceback, the signal's line after it, and 130."""
    import os

    import dexbot.cli as cli
    from dexbot.errors import DexbotError

    printed: list[str] = []
    say = cli._say

    def say_and_be_interrupted(line: str) -> None:
        printed.append(line)
        if len(printed) == 1:
            os.kill(os.getpid(), signal.SIGINT)  # delivered to the handler, raises here
        say(line)

    def run(_args):
        raise DexbotError("the plan names no task")

    monkeypatch.setattr(cli, "_say", say_and_be_interrupted)
    monkeypatch.setattr("dexbot.cli.log.run", run)
    before = signal.getsignal(signal.SIGINT)  # SIG_IGN in a background job, say
    status = cli.main(["log", "summary", "x.playlog"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 130
    assert printed == ["dexbot: error: the plan names no task",
                       "dexbot: interrupted by SIGINT (Ctrl-C)"]
    assert err == ["dexbot: interrupted by SIGINT (Ctrl-C)"]  # the error's print was cut
    assert signal.getsignal(signal.SIGINT) == before  # the caller's handler is back
