"""The command line's entry point: signal handling, the one-line errors with exit status 2,
and the dispatch to the command modules (imported only for the command that runs)."""

from __future__ import annotations

import importlib
import os
import shlex
import signal
import sys
import warnings

from ..errors import _ON_CLI, DnapgenError, on_cli
from .parser import build_parser

# command -> (module of dnapgen.cli, its function)
COMMANDS = {"fit": ("fit", "run"), "point": ("point", "run_point"),
            "generate": ("generate", "run"), "subjects": ("subjects", "run"),
            "pool-knots": ("subjects", "run_pool_knots"), "report": ("report", "run")}


def _on_signal(signum, frame):
    raise KeyboardInterrupt(signum)


def _interrupt_behind(exc):
    """The KeyboardInterrupt (SIGINT/SIGTERM) an exception was raised from, if any: a signal
    arriving inside C code that calls back into Python (numba loading its cache, say)
    surfaces as a SystemError, or as a PluginError wrapping one, raised from the interrupt."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return exc
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return None


def _redeliver_swallowed_interrupt(hook, previous):
    """An interrupt raised inside a C callback (numba loading its cache calls back through
    ctypes) is printed as "Exception ignored" and lost; send the signal again so that it
    is raised once the callback has returned."""
    exc = hook.exc_value
    if (isinstance(exc, KeyboardInterrupt) and exc.args and isinstance(exc.args[0], int)
            and not isinstance(exc.args[0], bool)):
        os.kill(os.getpid(), exc.args[0])
        return
    previous(hook)


def main(argv=None) -> int:
    for s in (signal.SIGINT, signal.SIGTERM):  # from here on an interrupt cleans up outputs
        try:
            signal.signal(s, _on_signal)
        except ValueError:  # not the main thread: the caller's handlers stay
            pass
    if not getattr(sys.unraisablehook, "_dnapgen", False):
        previous = sys.unraisablehook

        def hook(h, previous=previous):
            _redeliver_swallowed_interrupt(h, previous)
        hook._dnapgen = True
        sys.unraisablehook = hook
    try:
        return _main(argv)
    except KeyboardInterrupt as exc:
        return _interrupted(exc)


def _interrupted(exc) -> int:
    sig = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
    print("dnapgen: interrupted; no partial output was left", file=sys.stderr)
    return 128 + int(sig)


def _main(argv) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: usage errors exit 2, --help/--version exit 0
        return int(exc.code or 0)
    if args.command is None:
        parser.print_help()
        return 2
    warnings.simplefilter("default")
    warnings.formatwarning = lambda m, c, *a, **k: f"dnapgen: warning: {m}\n"
    token = on_cli()
    from ..export import COMMITTED
    n_committed = len(COMMITTED)
    try:
        try:
            return _run(args, argv)
        except Exception as exc:
            ki = _interrupt_behind(exc)
            if ki is None:
                raise
            raise ki from None
    except DnapgenError as exc:
        _end_progress_line()
        print(f"dnapgen: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        _end_progress_line()
        sig = exc.args[0] if exc.args and isinstance(exc.args[0], int) else signal.SIGINT
        done = COMMITTED[n_committed:]
        if done:  # the signal came after the output was renamed into place: it is whole
            print(f"dnapgen: output complete at {', '.join(str(p) for p in done)}; interrupted "
                  f"after it was written ({signal.Signals(sig).name}), so the exit status "
                  "says so, but the output stands complete", file=sys.stderr)
        else:
            print("dnapgen: interrupted; no partial output was left", file=sys.stderr)
        return 128 + int(sig)
    except BrokenPipeError:
        return 1
    except RecursionError:
        print("dnapgen: error: an input is nested too deeply to process; simplify it",
              file=sys.stderr)
        return 2
    except OverflowError as exc:
        print(f"dnapgen: error: a number is too large ({exc}); use values of a sensible size",
              file=sys.stderr)
        return 2
    except OSError as exc:  # disk full, permission denied, ...: outputs were aborted
        where = f" {exc.filename}" if getattr(exc, "filename", None) else ""
        print(f"dnapgen: error: cannot write{where}: {exc.strerror or exc}; free space or "
              "choose another --out", file=sys.stderr)
        return 2
    finally:
        _ON_CLI.reset(token)


def _end_progress_line():
    gen = sys.modules.get("dnapgen.pipeline.generate")  # a bar exists only if it was imported
    if gen is not None:
        gen.end_progress_line()


def _inputs(args) -> list:
    """Paths the command reads, which no output of it may be, contain or lie inside."""
    found = [getattr(args, "plugins_dir", None)]
    for name in ("profile", "from_profile", "run"):
        found.append(getattr(args, name, None))
    for name in ("recordings", "profiles"):
        found.extend(getattr(args, name, None) or [])
    return [p for p in found if p is not None]


def _run(args, argv) -> int:
    from ..outputs import reading

    with reading(*_inputs(args)):
        return _run_command(args, argv)


def _run_command(args, argv) -> int:
    from ..plugins import get_manager

    command = "dnapgen " + " ".join(shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    if args.command in ("plugins", "profiles"):  # no manager of the run's plugins needed
        from . import info
        return info.run_plugins(args) if args.command == "plugins" else info.run_profiles(args)
    manager = get_manager(args.plugins_dir)
    if args.command not in COMMANDS:
        return 2
    module, fn = COMMANDS[args.command]
    return getattr(importlib.import_module(f".{module}", __package__), fn)(args, manager, command)
