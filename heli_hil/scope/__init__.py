"""Live scopes: ``heli-hil run ... --scope [HOST:PORT]`` shows the flight in a browser while it flies.

The flying process writes each tick's record into a shared-memory ring (``ring``: no system
call, allocation or lock per tick); the scope server (``server``, its own process at normal
priority) reads it and serves the page (``static/``, uPlot vendored) and a Server-Sent Events
stream.  ``host`` is the flying process's side; ``config`` the ``[scope]`` table and the
``--scope`` option.  See docs/scope.md.
"""
from .config import ScopeConfig, parse_scope_arg, scope_from_table
from .host import Scope, start_scope

__all__ = ["Scope", "ScopeConfig", "parse_scope_arg", "scope_from_table", "start_scope"]
