"""The version of dse (the package root re-exports it; modules take it from here, so that none imports the
package root, whose main() is the entry point above every command)."""

__version__ = "0.9.0"
