"""What the benchmark scripts share: one case in a fresh interpreter, and its peak memory.

Each case runs in its own Python process so that its peak resident memory (``getrusage``) is its
own and no cache (JIT, tables) carries over from an earlier case.  Not a benchmark itself:
``make bench`` skips files whose names start with ``_``.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys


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
