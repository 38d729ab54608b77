"""The one exception family of the simulator.

The CLI turns any :class:`SimtestError` into a single ``error: ...`` line and exit
status 2; anything else is a bug and keeps its traceback.
"""


class SimtestError(Exception):
    """Base of every error caused by user input or the environment."""


class ScenarioError(SimtestError):
    """A scene or preset file is invalid; the message names file, key path and fix."""


class LLVMNotFoundError(SimtestError):
    """No LLVM >= 16 shared library for Dr.Jit's CPU backend was found."""


class StoreError(SimtestError):
    """A dataset store is missing, incomplete or damaged."""


class UsageError(SimtestError):
    """A command-line argument is invalid; the message names the option and the fix."""
