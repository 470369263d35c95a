"""``python -m a2s_slam.cli_entry COMMAND ...``: the console scripts without an installed entry point."""

import sys

from a2s_slam import cli

COMMANDS = {"ingest": cli.ingest_main, "status": cli.status_main, "view": cli.view_main, "register": cli.register_main,
            "evaluate": cli.evaluate_main}

if __name__ == "__main__":
    if len(sys.argv) < 2 or sys.argv[1] not in COMMANDS:
        sys.exit(f"usage: python -m a2s_slam.cli_entry {{{','.join(COMMANDS)}}} ...")
    COMMANDS[sys.argv[1]](sys.argv[2:])
