"""How graphpose's warnings reach the console: one ``warning: MESSAGE`` line each.

graphpose's messages name their file, frame or run; the path and source line of the code that
issued them (Python's default format) help nobody reading the console. The command line sets
this for its own process, and a comparison for each of its worker processes.
"""

from __future__ import annotations

import warnings


def one_line_warning(message, category, filename, lineno, line=None) -> str:
    """A warning as the console line ``warning: MESSAGE`` (``warnings.formatwarning``'s signature)."""
    return f"warning: {message}\n"


def use_one_line_warnings() -> None:
    """Format this process's warnings with :func:`one_line_warning` (a worker's initializer)."""
    warnings.formatwarning = one_line_warning
