"""Exit codes of the `vtrack` command and the one error type its subcommands raise.

main() prints a CliError as one line on stderr and exits with its code: never a traceback.
"""

from __future__ import annotations

EXIT_OK = 0
EXIT_ERROR = 1  # bad input: a missing or malformed file, a bad option value or configuration
EXIT_REFUSED = 2  # refused, by the vehicle or by the same validation run locally (also usage errors)
EXIT_UNREACHABLE = 3  # no router, no such vehicle, no reply or no telemetry in time
EXIT_NOT_FINISHED = 4  # upload --wait: accepted, but the run ended STOPPED, FAULT or replaced


class CliError(Exception):
    """A problem to report in one line, with the exit code that says what kind it is."""

    def __init__(self, message: str, code: int = EXIT_ERROR) -> None:
        super().__init__(message)
        self.code = code
