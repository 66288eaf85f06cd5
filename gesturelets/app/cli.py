"""The ``gesturelets`` command line. Each group of subcommands lives in ``app/commands/`` and
registers itself; heavy imports happen inside the command functions so ``--help`` stays fast."""
from __future__ import annotations

import argparse
import logging
import sys

from gesturelets.app.commands import benchmarks, gestures, pose, service
from gesturelets.app.errors import UserError

COMMAND_GROUPS = (pose, gestures, benchmarks, service)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="gesturelets",
        description="People's skeletons, track ids and online gesture events from camera frames: "
                    "the service and its tools.")
    parser.add_argument("-v", "--verbose", action="store_true", help="log more")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for group in COMMAND_GROUPS:
        group.register(sub)
    return parser


def _user_errors() -> tuple[type[BaseException], ...]:
    errors: list[type[BaseException]] = [UserError, FileNotFoundError, IsADirectoryError, NotADirectoryError]
    from gesturelets.skeletons.joints import UnknownJointSetError
    from gesturelets.skeletons.sequence_file import SkeletonFormatError
    errors += [UnknownJointSetError, SkeletonFormatError]
    return tuple(errors)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(args.func(args) or 0)
    except _user_errors() as e:
        print(f"gesturelets {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"gesturelets {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
