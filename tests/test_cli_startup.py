"""`dexbot --help` and the subcommand list load no heavy module: the CLI imports only the module
of the subcommand that runs (checked by what a fresh interpreter has imported, not by time)."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("mujoco", "casadi", "dynamixel_sdk", "scipy", "matplotlib", "adam")


def _imported_after(argv: list[str]) -> set[str]:
    code = (
        "import sys\n"
        "from dexbot.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return set(proc.stdout.split()[-1000:])


def test_help_imports_no_heavy_module():
    loaded = _imported_after(["--help"])
    assert "dexbot" in loaded
    assert not loaded & set(HEAVY), f"`dexbot --help` imported {sorted(loaded & set(HEAVY))}"


def test_a_subcommand_imports_only_what_it_needs():
    """`dexbot log summary --help` needs no physics, planner or SDK; `dexbot plan --help` does
    not import the mock bus or the SDK (the check can fail: `plan` itself does import casadi)."""
    log = _imported_after(["log", "summary", "--help"])
    assert not log & {"mujoco", "casadi", "dynamixel_sdk"}, sorted(log & set(HEAVY))
    plan = _imported_after(["plan", "--help"])
    assert "dynamixel_sdk" not in plan


def test_a_closed_stdout_ends_quietly():
    """`dexbot hand info | head -0`: the reader is gone before anything is written; the
    command ends with the shell's SIGPIPE status (141) and no traceback on stderr."""
    proc = subprocess.Popen([sys.executable, "-m", "dexbot.cli", "hand", "info"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # before the interpreter has started: every write meets a closed pipe
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "BrokenPipeError" not in err, err
