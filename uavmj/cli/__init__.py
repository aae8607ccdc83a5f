"""The ``uavmj`` command line: train, curriculum, eval, crossplay, render, reproduce, bench.

Each subcommand is a module of :mod:`uavmj.cli` (``bench``: :mod:`uavmj.cli.bench`, over the
suite of :mod:`uavmj.benchmarks.__main__`) that provides ``add_arguments(parser)`` and
``run(args) -> int`` and calls the library below it (:mod:`uavmj.experiments`,
:mod:`uavmj.agents`, ...); no command module imports torch, ray or matplotlib at import time, so
that ``uavmj --help`` stays fast.

Errors end a command with one line on stderr, ``uavmj <command>: error: <message>``, and exit
status 2 (bad input), 1 (other failure) or 130 (Ctrl-C); ``--debug`` or ``UAVMJ_DEBUG=1`` shows
the traceback (:mod:`uavmj.cli.errors`).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from uavmj import __version__, gl_backend_error
from uavmj.cli.errors import BAD_INPUT, debug_enabled, error_line, exit_status

#: subcommand -> (module, one-line help). Modules that do not exist yet are left out of --help.
COMMANDS: dict[str, tuple[str, str]] = {
    "scenarios": ("uavmj.cli.scenarios", "sample obstacle layouts into a scenario file"),
    "train": ("uavmj.cli.train", "train DDPG, TD3, SAC or MADDPG on one stage"),
    "curriculum": ("uavmj.cli.curriculum", "run the whole transfer curriculum"),
    "eval": ("uavmj.cli.eval", "Monte Carlo evaluation of a policy pair"),
    "crossplay": ("uavmj.cli.crossplay", "win-rate matrix of attackers against defenders"),
    "render": ("uavmj.cli.render", "render duels to mp4 / gif / png"),
    "reproduce": ("uavmj.cli.reproduce", "train or reuse policies and rebuild the results table"),
    "bench": ("uavmj.cli.bench", "run the benchmark suite"),
    "plot": ("uavmj.cli.plot", "plot training curves and win rates"),
    "sweep": ("uavmj.cli.sweep", "the curriculum over many seeds as Ray tasks (or in-process)"),
    "rounds": ("uavmj.cli.rounds", "round x round win-rate matrix of alternating rounds"),
    "team": ("uavmj.cli.team", "several defenders against one attacker, trained and evaluated"),
    "robustness": (
        "uavmj.cli.robustness",
        "win rates under slower actuators, lidar noise and dropout; sim-to-sim",
    ),
    "status": ("uavmj.cli.status", "where the training runs under a folder stand"),
    "report": (
        "uavmj.cli.report",
        "means and t-intervals over the seeds of a sweep: tables, curves",
    ),
    "arms": (
        "uavmj.cli.arms",
        "learning arms compared over seeds on stage 1 (IQM, P(improvement))",
    ),
    "loops": ("uavmj.cli.loops", "why stage-1 attackers time out: loops, turns away, detours"),
    "defence": ("uavmj.cli.defence", "what a defender's losses are made of: ends, interceptions"),
}


#: the destinations whose value may be empty (a figure without a title)
EMPTY_ALLOWED = frozenset({"title"})


def _load(module: str):
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as e:
        if e.name and module.startswith(e.name):
            return None
        raise


class Parser(argparse.ArgumentParser):
    """argparse with the one-line error of :mod:`uavmj.cli.errors`: no usage block, just
    ``uavmj <command>: error: <message>; see `uavmj <command> --help``` and exit status 2. Every
    subparser is one too (``add_subparsers`` makes parsers of its parser's class)."""

    def parse_known_args(self, args=None, namespace=None):
        self._given = list(sys.argv[1:] if args is None else args)
        ns, extras = super().parse_known_args(args, namespace)
        if not hasattr(ns, "_parser"):  # the innermost parser that ran (a subcommand's)
            ns._parser = self
        return ns, extras

    def parse_args(self, args=None, namespace=None):
        ns, extras = self.parse_known_args(args, namespace)
        parser = vars(ns).pop("_parser", self)
        if extras:  # name the command whose options they were not
            parser.error(f"unrecognized arguments: {' '.join(extras)}")
        return ns

    def _get_values(self, action, arg_strings):
        """An empty value (``--out ""``, ``--only ""``) is refused by name: argparse would take
        it as ``.`` (a path: the current folder) or as "all", which nobody means. A title may
        be empty."""
        if (
            action.nargs not in (argparse.PARSER, argparse.REMAINDER)
            and action.dest not in EMPTY_ALLOWED
            and any(not s.strip() for s in arg_strings)
        ):
            name = "/".join(action.option_strings) or action.metavar or action.dest
            self.error(f"argument {name}: an empty value: give one, or leave the option out")
        return super()._get_values(action, arg_strings)

    def _unknown_options(self) -> list[str]:
        """The options given to this parser that it does not know (argparse reports a missing
        required argument before them, though the misspelt option is the likelier mistake)."""
        known = self._option_string_actions
        out = []
        for arg in getattr(self, "_given", []):
            if arg == "--":
                break
            name = arg.split("=", 1)[0]
            if not arg.startswith("-") or self._negative_number_matcher.match(arg):
                continue
            if name in known or (name.startswith("--") and any(k.startswith(name) for k in known)):
                continue
            out.append(name)
        return out

    def error(self, message: str):
        if message.endswith("is required") or message.startswith("the following arguments are"):
            unknown = self._unknown_options()
            if unknown:
                message = f"unrecognized arguments: {' '.join(unknown)}; {message}"
        head = " ".join(self.prog.split()[:2])  # uavmj plot curves: the line starts "uavmj plot:"
        line = " ".join(message.split())
        self.exit(BAD_INPUT, f"{head}: error: {line}; see `{self.prog} --help`\n")


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="uavmj", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"uavmj {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of an error (also: environment UAVMJ_DEBUG=1)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        mod = _load(module)
        if mod is None or not hasattr(mod, "add_arguments"):
            continue
        p = sub.add_parser(name, help=help_text, description=help_text)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one ``uavmj`` command; returns its exit status (see the module docstring)."""
    gl_error = gl_backend_error()  # before the commands' modules import mujoco, which would fail
    if gl_error is not None:
        words = sys.argv[1:] if argv is None else argv
        command = next((w for w in words if not w.startswith("-")), None)
        prog = f"uavmj {command}" if command in COMMANDS else "uavmj"
        print(f"{prog}: error: {gl_error}", file=sys.stderr)
        return 2
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
    except KeyboardInterrupt:
        print("uavmj: error: interrupted", file=sys.stderr)
        return 130
    if not getattr(args, "_run", None):
        parser.print_help()
        return 1
    try:
        return int(args._run(args) or 0)
    except (Exception, KeyboardInterrupt) as e:
        status = exit_status(e)
        if status is None or debug_enabled(args.debug):
            raise
        print(f"uavmj {args.command}: error: {error_line(e)}", file=sys.stderr)
        return status


if __name__ == "__main__":
    raise SystemExit(main())
