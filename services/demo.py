"""``adit demo``: the main job on the embedded defaults (what ``make demo`` runs).

Until the flight stack lands this runs the diagnostics profile (``deploy/chatter.toml``) under
the supervisor for ``--duration`` seconds — every service its own process, everything recorded to
MCAP — and prints the recording's summary, the same as ``adit info``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

DEFAULT_PROFILE = Path(__file__).resolve().parent.parent / "deploy" / "chatter.toml"


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--profile", default=str(DEFAULT_PROFILE), help="profile to run")
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="how long to run the stack (default 10 s)")
    p.add_argument("--run-dir", default=None, metavar="DIR")


def demo(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir or
                   f"recordings/demo-{datetime.now(UTC).strftime('%Y%m%d-%H%M%S')}")
    adit = [sys.executable, "-m", "services.cli"]
    print(f"adit demo: launching {args.profile} for {args.duration:g} s into {run_dir}")
    rc = subprocess.call([*adit, "launch", args.profile, "--duration", str(args.duration),
                          "--run-dir", str(run_dir), "--no-status"])
    if rc != 0:
        print(f"adit demo: the stack exited with status {rc}; logs in {run_dir}/logs",
              file=sys.stderr)
        return rc
    recordings = sorted(run_dir.glob("*.mcap"))
    if not recordings:
        print(f"adit demo: no recording in {run_dir}", file=sys.stderr)
        return 1
    for rec in recordings:
        rc = subprocess.call([*adit, "info", str(rec)]) or rc
    return rc
