"""The ``npbrs`` command. Every command is a thin wrapper over the Python API; user errors print one
clear message (no traceback) and exit with status 2."""

from __future__ import annotations

import sys


def _prepare_environment() -> None:
    """One XLA host device per core so that chains run in parallel, CPU, Agg (before the first jax import)."""
    from npbrs._jaxsetup import prepare_environment

    prepare_environment()


def _only_help(args) -> bool:
    """Whether the command line asks for help and nothing else (no command runs, so JAX is not needed)."""
    return not args or "--help" in args


def main(argv=None) -> int:
    """Entry point of the console script."""
    _prepare_environment()
    if not _only_help(sys.argv[1:] if argv is None else list(argv)):
        # JAX (about a second to import) only for a command that runs; help prints at once
        from npbrs._jaxsetup import configure_jax

        configure_jax()
        import numpyro  # noqa: F401  (before arviz)

    from npbrs._app import app
    from npbrs.errors import NpbrsError

    try:
        app(args=argv, standalone_mode=False)
    except NpbrsError as exc:
        print(f"npbrs: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("npbrs: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # usage errors of the command-line parser arrive here in non-standalone mode
        import typer
        from typer._click import exceptions as click_exceptions  # typer bundles its own click

        if isinstance(exc, click_exceptions.ClickException):
            exc.show()
            return 2
        if isinstance(exc, typer.Abort):
            return 1
        raise
    return 0


if __name__ == "__main__":
    sys.exit(main())
