"""The viewer's command-line options, apart from the viewer: building the CLI's parser imports
this and nothing heavy (``riskmppi --help`` took 5.5 s when it imported the feeds, torch and the
gate with them)."""

from __future__ import annotations

__all__ = ["add_server_arguments", "add_view_arguments"]


def add_server_arguments(parser) -> None:
    """``--port P`` and ``--host H`` of the viewer's web server (127.0.0.1 unless told otherwise)."""
    parser.add_argument("--port", type=int, default=8080, metavar="P", help="viewer port (default 8080)")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        metavar="H",
        help="viewer interface (default 127.0.0.1, this machine only)",
    )


def add_view_arguments(parser) -> None:
    """``--view``, ``--port P`` and ``--host H`` for a command that can show a live viewer."""
    parser.add_argument("--view", action="store_true", help="show the planner live in the browser (viser)")
    add_server_arguments(parser)
