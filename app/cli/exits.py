"""The command line's one exit-code table, and the one way a command fails.

======  =====================================================================================
code    meaning
======  =====================================================================================
0       done
1       anything else: an internal error, an I/O error, a stop by Ctrl-C
2       invalid input: a bad request field, machine-config key, argument or plan directory
        (the message names it and the rule)
3       a valid request this machine cannot execute (reach, workspace, limits, verification)
4       a drive or bus fault (while commissioning, enabling, homing or running)
======  =====================================================================================

An internal error is never reported as a drive fault. Every failure is one line on stderr:
``moldclean: error: <message>``.
"""
from __future__ import annotations

import sys
from enum import IntEnum

from ..jobs.states import CAUSE_DRIVE, CAUSE_INFEASIBLE, CAUSE_INTERNAL, CAUSE_INVALID


class Exit(IntEnum):
    OK = 0
    ERROR = 1
    INVALID = 2
    INFEASIBLE = 3
    FAULT = 4


#: a faulted job's ``stats["cause"]`` (app.jobs.states.CAUSE_*) → exit code
CAUSE_EXIT = {CAUSE_DRIVE: Exit.FAULT, CAUSE_INFEASIBLE: Exit.INFEASIBLE,
              CAUSE_INVALID: Exit.INVALID, CAUSE_INTERNAL: Exit.ERROR}


def fail(code: Exit, message: str) -> int:
    """Print the one-line error and return ``code``."""
    text = " ".join(str(message).split())  # one line, whatever the message held
    print(f"moldclean: error: {text}", file=sys.stderr)
    return int(code)
