"""The ``adit`` command line. ``adit --help`` lists the subcommands; each has ``--help``.

Each subcommand is a function ``(args: argparse.Namespace) -> int`` imported only when used,
so ``adit --help`` stays fast and one broken command cannot break the others.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence

from services.runtime.config import ConfigError

_Adder = Callable[[argparse.ArgumentParser], None]


def _profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a profile value, e.g. services.talker.params.rate_hz=20 "
                        "(value parsed as TOML; repeatable)")
    add_instance_arg(p)


def add_instance_arg(p: argparse.ArgumentParser) -> None:
    """``--instance N``: ``--set deploy.instance=N`` (services.runtime.instance)."""
    p.add_argument("--instance", "-i", type=int, default=None, metavar="N",
                   help="run as instance N (0..39): every port of the profile + N, as PX4 "
                        "SITL's -i, so several stacks run on one computer (default: the "
                        "profile's [deploy] instance, 0)")


def _launch_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", help="deploy/<profile>.toml")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop everything after S seconds (default: until Ctrl-C)")
    p.add_argument("--run-dir", default=None, metavar="DIR",
                   help="run folder for logs and recordings (default: a new one under "
                        "[supervisor] run_root)")
    p.add_argument("--no-status", action="store_true", help="do not draw the status table")
    _profile_args(p)


def _check_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", nargs="+", help="profiles to validate")
    _profile_args(p)


def _service_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", help="the service's name in the profile")
    p.add_argument("--profile", required=True, help="deploy/<profile>.toml")
    p.add_argument("--run-dir", default=None, metavar="DIR")
    _profile_args(p)


def _record_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicle", default="adit1", help="vehicle namespace (adit/<vehicle>/...)")
    p.add_argument("--hub", default=None, help="bus hub endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--topics", nargs="+", default=None, metavar="KEYEXPR",
                   help="key expressions to record, relative to adit/<vehicle>/ (default: all)")
    p.add_argument("--out", default=None, metavar="DIR", help="output folder (default: "
                   "recordings/record-<UTC time>)")
    p.add_argument("--duration", type=float, default=None, metavar="S")
    p.add_argument("--split-size-mb", type=float, default=None)
    p.add_argument("--split-duration-s", type=float, default=None)


def _replay_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--start", type=float, default=None, metavar="S",
                   help="skip the first S seconds of the recording")
    p.add_argument("--end", type=float, default=None, metavar="S",
                   help="stop S seconds after the recording's start")
    p.add_argument("--topics", nargs="+", default=None, metavar="KEYEXPR",
                   help="only replay keys matching these key expressions (full keys, e.g. "
                        "'adit/*/sensors/**')")
    p.add_argument("--hub", default=None, help="bus hub endpoint (default tcp/127.0.0.1:7447)")
    p.add_argument("--no-clock", action="store_true",
                   help="do not publish the clock topic from the recording")


def _info_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="recording (.mcap)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--verify", action="store_true",
                   help="read every chunk and check its CRC (and the data section's); name "
                        "damaged chunks; exit 3 on any damage")


def _recover_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", help="a crashed (unfinished) or damaged recording (.mcap)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="where to write the finished copy (default: <file>.recovered.mcap)")


def _units_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("profile", help="deploy/<profile>.toml")
    p.add_argument("--out", default="deploy/systemd", help="folder for the unit files")
    p.add_argument("--prefix", default="/opt/adit", help="where adit is installed on the NUC")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if the files in --out differ from what would be generated")


# name -> (help, argument adder, "module:function")
COMMANDS: dict[str, tuple[str, _Adder, str]] = {
    "launch": ("start a profile's services as supervised processes", _launch_args,
               "services.runtime.supervisor.commands:launch"),
    "check": ("validate profiles without starting anything", _check_args,
              "services.runtime.supervisor.commands:check"),
    "service": ("run one service of a profile in this process (a per-service daemon)",
                _service_args, "services.runtime.supervisor.commands:service"),
    "units": ("generate systemd units for a profile's services", _units_args,
              "services.runtime.supervisor.systemd:command"),
    "keys": ("make a development CA and per-service TLS keys for an authenticated bus "
             "([bus.tls])", lambda p: importlib.import_module("services.runtime.keys")
             .add_keys_args(p), "services.runtime.keys:keys_command"),
    "record": ("record bus topics to MCAP", _record_args,
               "services.runtime.recorder.commands:record"),
    "replay": ("republish an MCAP recording onto the bus", _replay_args,
               "services.runtime.recorder.commands:replay"),
    "info": ("summarise an MCAP recording (topics, counts, rates, duration)", _info_args,
             "services.runtime.recorder.commands:info"),
    "recover": ("rewrite a crashed or damaged MCAP recording into a finished one",
                _recover_args, "services.runtime.recorder.commands:recover"),
    "view": ("show the running stack live in Foxglove (a WebSocket bridge on the bus)",
             lambda p: importlib.import_module("services.tools.view").add_args(p),
             "services.tools.view:view"),
    "sim": ("launch the simulator (deploy/sim.toml) with a world and stepping mode",
            lambda p: importlib.import_module("services.tools.sim_cli").add_args(p),
            "services.tools.sim_cli:sim"),
    "world": ("export a simulated world's ground truth (mesh, design profiles, centreline)",
              lambda p: importlib.import_module("services.tools.sim_cli").add_world_args(p),
              "services.tools.sim_cli:world"),
    "mission": ("fly a mission in simulation (deploy/mission.toml) and print its summary",
                lambda p: importlib.import_module("services.tools.mission_cli").add_args(p),
                "services.tools.mission_cli:mission"),
    "eval": ("fly a matrix of worlds x seeds with the profile frozen; write the table "
             "(completion, collisions, speed, centring, clearance, EKF RMSE, wall time)",
             lambda p: importlib.import_module("services.tools.eval").add_args(p),
             "services.tools.eval:eval_command"),
    "images": ("list a run's camera frames and poses; --export writes them as files + CSV/JSON",
               lambda p: importlib.import_module("services.inspection.commands")
               .add_images_args(p),
               "services.inspection.commands:images"),
    "reconstruct": ("selection -> SfM -> dense -> cross-sections -> report for a run",
                    lambda p: importlib.import_module("services.inspection.commands")
                    .add_reconstruct_args(p),
                    "services.inspection.commands:reconstruct"),
    "chunked": ("a long run reconstructed in overlapping chunks on a Dask cluster, merged "
                "and analysed (deviation map, anomalies, clearance, exports)",
                lambda p: importlib.import_module("services.inspection.chunked_job").add_args(p),
                "services.inspection.chunked_job:chunked"),
    "sections": ("cross-sections, deviation map, anomalies and clearance of any point cloud "
                 "(PLY, LAS/LAZ, E57) against a design profile",
                 lambda p: importlib.import_module("services.inspection.analysis.commands")
                 .add_sections_args(p),
                 "services.inspection.analysis.commands:sections"),
    "compare": ("change between two surveys of a tunnel: convergence chords, area change, "
                "change map",
                lambda p: importlib.import_module("services.inspection.analysis.commands")
                .add_compare_args(p),
                "services.inspection.analysis.commands:compare"),
    "demo": ("run the main job on the embedded defaults (what `make demo` runs)",
             lambda p: importlib.import_module("services.tools.demo").add_args(p),
             "services.tools.demo:demo"),
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole parser, or (``only``) every subcommand listed but only that one's arguments
    added: several adders import their command's module, and a per-service daemon
    (``adit service``) must not pay for importing the inspection, the viewer and the
    simulator's commands at every (re)start."""
    parser = argparse.ArgumentParser(
        prog="adit",
        description="adit: autonomous tunnel inspection stack (navigation, control, "
                    "recording, reconstruction).")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, adder, _target) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        if only is None or name == only:
            adder(p)
    return parser


def _command_of(argv: Sequence[str]) -> str:
    """The subcommand ``argv`` names (its first word not starting with '-'), or ''."""
    word = next((a for a in argv if not a.startswith("-")), "")
    return word if word in COMMANDS else ""


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(only=_command_of(argv))
    args = parser.parse_args(argv)
    if not args.command:
        parser.print_help()
        return 2
    module_name, _, func = COMMANDS[args.command][2].partition(":")
    handler = getattr(importlib.import_module(module_name), func)
    try:
        return int(handler(args) or 0)
    except ConfigError as exc:
        print(f"adit {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


def run() -> None:
    """Console entry point: :func:`main`, then leave without interpreter finalisation.

    Zenoh's native threads can still be calling into Python while the interpreter tears down,
    which aborts the process ("FATAL: exception not rethrown", exit -6) even though the command
    finished cleanly. Every command has closed its files and its bus by the time ``main``
    returns, so we flush the standard streams and exit directly.
    """
    try:
        rc = main()
    except BrokenPipeError:  # `adit info x.mcap | head`
        rc = 0
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(rc)


if __name__ == "__main__":
    run()
