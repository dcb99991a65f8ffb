"""``python -m pamrig``: the same command as ``pamrig``."""

import sys


def _clear_interrupt_mark() -> None:
    """Let the exit status be the one pamrig chose (130 after Ctrl-C, one line).

    Under ``python -m``, CPython ends the process by SIGINT at exit (status -2 to a parent
    process, not 130) if a KeyboardInterrupt once came out of an ``eval`` or ``exec`` of a
    string, even one pamrig caught: ``namedtuple`` makes such an eval, so a Ctrl-C during
    the import of numba and many other modules leaves that mark. Evaluating a string
    clears it."""
    eval("None")


try:
    from .interrupts import deferred

    with deferred() as loading:
        from .cli import main
    loading.check()
except KeyboardInterrupt:   # Ctrl-C while the command is still being loaded: nothing touched
    if sys.stderr is not None:   # started with stderr closed: nothing to say it on
        sys.stderr.write("interrupted\n")
    _clear_interrupt_mark()
    sys.exit(130)

if __name__ == "__main__":
    try:
        main(prog_name="pamrig")
    finally:
        _clear_interrupt_mark()
