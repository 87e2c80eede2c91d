"""``swarm-study course check FILE``: validate a course and print its JSON summary."""

from __future__ import annotations

import argparse
import json

from sim.course import load_course


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("course", help="course files")
    csub = p.add_subparsers(dest="course_command", metavar="ACTION", required=True)
    check = csub.add_parser("check", help="validate a course file and print a JSON summary")
    check.add_argument("file", help="course TOML file (or a built-in id: practice, course1, ...)")
    check.set_defaults(func=run_check)


def run_check(args: argparse.Namespace) -> int:
    course = load_course(args.file)
    print(json.dumps(course.summary(), indent=2))
    return 0
