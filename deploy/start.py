"""The `qlacs` command's entry point: the CLI (`deploy.cli`), and Ctrl-C before a command
took the signals over.

Importing the CLI takes a second or more on a loaded machine; a Ctrl-C meanwhile is a
KeyboardInterrupt, and nothing of a mission has started yet. It ends as an interruption does
(exit 130, one line), not as a traceback; `run --json` and `launch --json` still print a
report's JSON, with `interrupted: true`."""

from __future__ import annotations

import json
import sys


def main() -> None:
    try:
        from deploy.cli import main as cli_main

        cli_main()
    except KeyboardInterrupt:
        from qlacs_kernel.entry import EXIT_INTERRUPTED  # here: the try must cover imports

        argv = sys.argv[1:]
        if "--json" in argv and argv[:1] in (["run"], ["launch"]):
            sys.stdout.write(json.dumps({"complete": False, "interrupted": True,
                                         "aborted": "interrupted before the mission started"})
                             + "\n")
        sys.stderr.write("interrupted: nothing was started\n")
        raise SystemExit(EXIT_INTERRUPTED) from None
