"""``trike keygen PATH``: a new random SecOC key (AES-128) for the RCU and the brake unit.

The file holds 32 hex digits and is created with mode 0600; an existing file is never
overwritten. Give the same file to both nodes (``--key PATH``, ``[secoc] key_file`` in
their TOML, or ``$TRIKE_SECOC_KEY``). The key is never printed.
"""
from __future__ import annotations

import argparse
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = """examples:
  trike keygen ~/.config/trike/secoc.key
  trike sim --key ~/.config/trike/secoc.key
  TRIKE_SECOC_KEY=~/.config/trike/secoc.key trike hil

Exit status: 0 written, 2 when PATH exists, its directory is missing or it cannot be created."""
    parser.add_argument("path", metavar="PATH", help="key file to create (must not exist)")


def run(args: argparse.Namespace) -> int:
    from dbc.secoc import write_new_key

    p = write_new_key(args.path)   # SecOcKeyError (a ValueError): one line on stderr, exit 2
    print(f"trike keygen: wrote a new 128-bit SecOC key to {p} (mode 0600)", file=sys.stderr)
    return 0
