"""What the benchmark scripts share: one case in a fresh interpreter, and its peak memory.

Each case runs in its own Python process so that its peak resident memory (``getrusage``) is its
own and no cache (JIT, tables) carries over from an earlier case.  Not a benchmark itself:
``make bench`` skips files whose names start with ``_``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
from collections.abc import Callable


def run_case(script: str, flag: str, spec: dict, label: str) -> object:
    """Run ``script flag JSON(spec)`` in a fresh interpreter; its result is the JSON on the last
    line of its stdout.  A failing case prints its stderr and raises RuntimeError."""
    cmd = [sys.executable, script, flag, json.dumps(spec)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise RuntimeError(f"case {label} failed (exit {proc.returncode}), see above")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MB (Linux reports kB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main_or_child(
    description: str, quick_help: str, case: Callable[[dict], object]
) -> argparse.Namespace | None:
    """Parse ``--quick`` and the hidden ``--child JSON``.  A child runs ``case(spec)``, prints
    its JSON result (what :func:`run_case` reads) and gets None; the parent gets its args."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(case(json.loads(args.child))))
        return None
    return args


def machine() -> dict[str, object]:
    """The machine a benchmark ran on, for its JSON (the load average tells how busy it was)."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor(),
        "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "load_average_at_start": os.getloadavg(),
    }
