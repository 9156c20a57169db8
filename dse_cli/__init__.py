"""dse: driving swarm evolution — evolve FSM controllers for TurtleBot3 robots in headless PyBullet."""

from .version import __version__

__all__ = ["__version__", "main"]


def main() -> None:
    """The `dse` command. A Ctrl-C while its modules load (before any command runs) ends it quietly
    with exit code 130, as one inside a command does."""
    import sys

    try:
        from .cli import main as cli_main

        cli_main()
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        raise SystemExit(130) from None
